"""The control layer's subcommands: ``helixjax follow`` (:mod:`.follow`) and ``helixjax tune``
(:mod:`.tune`), registered through the ``helixjax.commands`` entry points (pyproject.toml).
The jobs they run are imported when the command runs, so ``helixjax --help`` stays fast."""

__all__: list = []
