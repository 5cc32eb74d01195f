"""`python -m trustnav` is the `trustnav` command."""

from trustnav.cli import main

main()
