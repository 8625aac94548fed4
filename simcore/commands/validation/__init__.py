"""The validation report (docs/validation.md): the solver against laboratory laws.

``experiments`` holds one small function per experiment (a scene, a measurement, the
reference and its tolerance) that both the tests and the report call; ``report`` runs
every experiment over its full grid, plots it and writes the page:
``python -m simcore.commands.validation``.
"""
