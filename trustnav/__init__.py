"""trustnav command line, process launcher, introspection, recorder, replay and dashboard bridge."""
