"""``perp tune`` (design §4.8): the tune file's search space (``space``), the Optuna search
whose trials are the pipeline's own PCPs scored on the twin (``search``), and the search's
figures (``figures``)."""
