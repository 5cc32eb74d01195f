"""trustnav contract: typed messages, their key expressions and the binary codec.

Every service shares only this package (and `trustnav_bus`). Nothing here talks to the network."""
