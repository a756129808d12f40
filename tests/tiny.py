"""A tiny synthetic BOP dataset for tests, benchmarks and smoke runs (a second or so on a CPU).

One asymmetric-looking object (a 60 x 40 x 30 mm box whose vertex colours follow the object coordinates, so
its appearance fixes its pose), written as ``models/`` and rendered by :func:`hccepose.synth.generate_split`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hccepose.bop.models_dir import save_models_dir
from hccepose.mesh import Mesh

TINY_OBJ_ID = 1


def coloured_box(extents: tuple[float, float, float] = (60.0, 40.0, 30.0), subdivisions: int = 2) -> Mesh:
    """A centred box mesh, faces split ``subdivisions`` times, vertex colour = normalised coordinate (RGB)."""
    import trimesh

    tm = trimesh.creation.box(extents=extents)
    for _ in range(subdivisions):
        tm = tm.subdivide()
    v = np.asarray(tm.vertices, dtype=np.float64)
    colours = np.round((v - v.min(0)) / np.ptp(v, axis=0) * 200 + 40).astype(np.uint8)
    return Mesh(vertices=v, faces=np.asarray(tm.faces, dtype=np.int64), vertex_colors=colours, uv=None,
                texture=None, name="coloured-box")


def tiny_dataset(root: str | Path, splits: dict[str, int] | None = None, images_per_scene: int = 4,
                 width: int = 160, height: int = 120, seed: int = 0, distractors: int = 1) -> Path:
    """Write ``root/models`` and, per split name, that many scenes of ``images_per_scene`` images (one target
    instance each) of the coloured box (obj_id 1). Default: 2 scenes of ``train_pbr``. Returns root."""
    from hccepose.synth.generate import SynthConfig, generate_split

    root = Path(root)
    save_models_dir(root / "models", {TINY_OBJ_ID: coloured_box()})
    for i, (split, scenes) in enumerate((splits or {"train_pbr": 2}).items()):
        generate_split(SynthConfig(out=root, split=split, scenes=scenes, images_per_scene=images_per_scene,
                                   seed=seed + i, models_dir=root / "models", width=width, height=height,
                                   targets_per_scene=(1, 1), distractors=distractors, progress=False,
                                   overwrite=True))
    return root
