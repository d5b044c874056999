"""The pipeline's stages. Each finds its inputs through the ``need`` it is handed
(``stages/plan.py``), builds (or reuses) its artifact and returns it; what each kind is made
from is declared once in ``perp_cli.pipeline``. Stages call the library; never the CLI."""
