"""trustnav command line, process supervisor, introspection, recorder, replay and dashboard bridge."""
