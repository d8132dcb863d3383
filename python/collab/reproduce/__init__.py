"""``collab reproduce``: the paper's experiments on this stack, one command each.

    collab reproduce table2 --suite MT10 --models ckpt:DIR,...|noisy-scripted --n 32,16,8,4,2,1 \\
                            [--tasks T ...] [--episodes-per-task K] --out DIR
    collab reproduce learning --models ckpt:DIR,... --demos DIR --out DIR     # through collabd
    collab reproduce adaptive --models ckpt:DIR,... --share 0.2 --out DIR      # beyond the paper
    collab reproduce results [--out docs/results.md]                           # the results page

Every experiment is a set of `collab evaluate` runs (`collab.evaluate.evaluate`) on one seed
set, so any two of its evaluations pair up episode by episode. Each evaluation is saved under
``OUT/evals/<model>/<mode>.json`` (or under ``--evals DIR``, which experiments can share) as
it finishes and reused when a command runs again with the same settings (a long run that
stops resumes where it stopped; a changed setting runs again). What a command prints and
writes (``table.md``, ``results.json``, a PNG) is computed from those files alone
(`table2.build`, `adaptive.build`, `learning.build`): the arithmetic is testable without
running an episode.

Importing this package imports neither MuJoCo nor torch.
"""

from .config import AdaptiveConfig, LearningConfig, ResultsConfig, Table2Config

__all__ = ["AdaptiveConfig", "LearningConfig", "ResultsConfig", "Table2Config"]
