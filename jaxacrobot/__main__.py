"""`python -m jaxacrobot` is the `jaxacrobot` command."""

from jaxacrobot.cli import main

raise SystemExit(main())
