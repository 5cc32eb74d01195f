"""`trustnav demo`: the whole stack flying a simulated quadrotor through a warehouse with glass."""
