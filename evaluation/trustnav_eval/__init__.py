"""trustnav's evaluation harness: the one package that composes the simulator and every service."""
