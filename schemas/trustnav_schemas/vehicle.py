"""What the vehicle may fly: the limits every plan keeps.

The planner chooses among candidates within them and the gateway refuses a plan beyond them;
both take their defaults from here, so the two cannot drift apart. Per-airframe values go into
each service's configuration (the planner's and the gateway's settings), equal on both sides.
"""

#: [m/s] the highest waypoint speed of a plan
MAX_SPEED_MPS = 3.0
#: [m/s^2] the highest waypoint acceleration of a plan (second differences of its waypoints)
MAX_ACCEL_MPS2 = 6.0
