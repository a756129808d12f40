"""The arms of the paper's ablations, fixed by the paper (nothing here is chosen on data).

A *network* is one training setting (code scheme and loss weighting) over the ablation's base settings; an
*inference* variant is one set of :class:`hccepose.inference.settings.InferenceSettings` changes (leaf names); an
*arm* of a study is a network with an inference variant. Arms that name the same network and variant share
one training and one prediction per seed: HCCE with h3 and the default inference is the codec study's HCCE,
the weighting study's h3 and the strategy study's bfu.

- ``codec`` (paper Table 1, IC-BIN, ADD(-S) %): HBCE, CCE and HCCE, each with the h3 weighting (CCE has one
  level, so its weights are 1 whatever the weighting), same data, steps and seeds. The paper's ZebraPose row
  (binary codes of a hierarchical vertex grouping, decoded to vertices) needs per-vertex class labels and a
  vertex decoder, which this code does not have; HBCE is its per-axis binary analogue.
- ``weighting`` (Table 1): HCCE with h0 (uniform), h1 (one histogram, as ZebraPose) and h3 (one per surface
  and component, the method).
- ``strategy`` (paper Table 2, as the issue quotes it: mean over objects): correspondences from the front
  surface only (f), the back only (b), both (bf) and both with the interior points (bfu, the method), on the
  HCCE-h3 networks (inference only); and the RANSAC inlier threshold's floor in network output pixels
  (0.75, 1.5 = the default, 3), the threshold that binds at both the CPU and the paper scale (the 2 px
  image threshold stays).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hccepose.core.errors import ConfigError

STUDIES = ("codec", "weighting", "strategy")


@dataclass(frozen=True)
class Network:
    """One training setting of the ablation: what differs from the base settings."""

    name: str
    scheme: str
    weighting: str

    def changes(self) -> dict[str, Any]:
        """The TrainConfig leaf settings this network sets over the base (the same two keys for every network,
        so two networks' configs differ exactly where their values do)."""
        return {"scheme": self.scheme, "weighting": self.weighting}


@dataclass(frozen=True)
class Inference:
    """One inference variant: InferenceSettings fields changed from the defaults."""

    name: str
    changes: tuple[tuple[str, Any], ...] = ()

    def settings(self) -> dict[str, Any]:
        return dict(self.changes)


@dataclass(frozen=True)
class Arm:
    """One row of a study's table."""

    study: str
    name: str
    network: str
    inference: str
    paper: float | None = None  # the paper's number (%), None where the paper has none
    factor: str = ""  # the table block inside a study ("correspondences", "threshold")

    @property
    def id(self) -> str:
        return f"{self.study}/{self.name}"


NETWORKS: dict[str, Network] = {n.name: n for n in (
    Network("hcce-h3", "hcce", "h3"),
    Network("hcce-h1", "hcce", "h1"),
    Network("hcce-h0", "hcce", "h0"),
    Network("hbce-h3", "hbce", "h3"),
    Network("cce-h3", "cce", "h3"),
)}

INFERENCES: dict[str, Inference] = {v.name: v for v in (
    Inference("default"),
    Inference("f", (("strategy", "f"),)),
    Inference("b", (("strategy", "b"),)),
    Inference("bf", (("strategy", "bf"),)),
    Inference("thr0.75", (("threshold_output_px", 0.75),)),
    Inference("thr3", (("threshold_output_px", 3.0),)),
)}

#: the paper's metric per study (what its numbers are)
PAPER_METRIC = {"codec": "Table 1: IC-BIN ADD(-S) %", "weighting": "Table 1: IC-BIN ADD(-S) %",
                "strategy": "Table 2: mean over objects %"}

ARMS: tuple[Arm, ...] = (
    Arm("codec", "HBCE", "hbce-h3", "default", 56.82),
    Arm("codec", "CCE", "cce-h3", "default", 55.42),
    Arm("codec", "HCCE", "hcce-h3", "default", 61.95),
    Arm("weighting", "h0", "hcce-h0", "default", 61.35),
    Arm("weighting", "h1", "hcce-h1", "default", 60.44),
    Arm("weighting", "h3", "hcce-h3", "default", 61.95),
    Arm("strategy", "f", "hcce-h3", "f", 82.2, "correspondences"),
    Arm("strategy", "b", "hcce-h3", "b", 81.3, "correspondences"),
    Arm("strategy", "bf", "hcce-h3", "bf", 82.6, "correspondences"),
    Arm("strategy", "bfu", "hcce-h3", "default", 83.3, "correspondences"),
    Arm("strategy", "thr0.75", "hcce-h3", "thr0.75", None, "threshold"),
    Arm("strategy", "thr1.5", "hcce-h3", "default", None, "threshold"),
    Arm("strategy", "thr3", "hcce-h3", "thr3", None, "threshold"),
)

#: the paper's rows without an arm here, with the reason (shown beside the tables)
NOT_RUN = {"codec": [("ZebraPose (binary vertex codes)", 55.85, "needs per-vertex class labels and a vertex "
                                                                 "decoder; HBCE is its per-axis binary analogue")]}


def parse_studies(spec: str | list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """``all``, one study name, or a comma-separated list -> study names in the order of :data:`STUDIES`
    (ConfigError naming the field ``studies``)."""
    parts = spec.split(",") if isinstance(spec, str) else list(spec)
    names = {p.strip() for p in parts if p.strip()}
    if "all" in names:
        return STUDIES
    unknown = sorted(names - set(STUDIES))
    if unknown or not names:
        raise ConfigError(f"must be all or one or more of {', '.join(STUDIES)} (comma-separated), got {spec!r}",
                          field="studies")
    return tuple(s for s in STUDIES if s in names)


def study_arms(studies: tuple[str, ...]) -> list[Arm]:
    """The arms of the given studies, in table order."""
    return [a for a in ARMS if a.study in studies]


def units(studies: tuple[str, ...]) -> dict[str, list[str]]:
    """network name -> the inference variants its predictions need (the work of one seed), in a fixed order."""
    out: dict[str, list[str]] = {}
    for arm in study_arms(studies):
        variants = out.setdefault(arm.network, [])
        if arm.inference not in variants:
            variants.append(arm.inference)
    return out


def paper_comparisons(arms: list[Arm]) -> list[tuple[Arm, Arm]]:
    """Pairs (a, b) of arms of one study and factor, a listed before b; every pair of the block."""
    pairs = []
    for i, a in enumerate(arms):
        for b in arms[i + 1:]:
            if a.study == b.study and a.factor == b.factor:
                pairs.append((a, b))
    return pairs
