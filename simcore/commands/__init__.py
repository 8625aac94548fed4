"""The commands of the ``simcore`` executable, one module a command (cli.py dispatches)."""
