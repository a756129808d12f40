"""``hccepose ablate``: the paper's ablations (code schemes, loss weightings, correspondence strategies and the
PnP threshold) rerun with one command over several seeds, with bootstrap intervals and paired tests.

:mod:`.arms` (the arms, fixed by the paper), :mod:`.runner` (training, prediction and scoring, cached and
resumable, one unit per GPU), :mod:`.scoring` (per-instance scores), :mod:`.stats` (bootstrap and tests),
:mod:`.summary` (ablation.json / ablation.md), :mod:`.page` (the HTML page)."""

from hccepose.ablate.arms import ARMS, INFERENCES, NETWORKS, STUDIES, Arm, parse_studies
from hccepose.ablate.runner import AblationConfig, run_ablation

__all__ = ["ARMS", "INFERENCES", "NETWORKS", "STUDIES", "AblationConfig", "Arm", "parse_studies", "run_ablation"]
