"""`python -m inspectfly_logs ...`: the same as the `inspectfly` command (a venv without its script on PATH)."""

from .cli import main

main()
