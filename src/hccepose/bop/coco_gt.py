"""scene_gt_coco[_modal][_CAM].json: a scene's ground truth as a COCO instance file (the bop_toolkit's
calc_gt_coco.py), read, written, and built from the masks by the same rule when a scene has no such file.

``images`` {id = im_id, width, height, file_name}; ``annotations`` {id, image_id, category_id = obj_id, bbox
[x, y, w, h], segmentation (RLE of the visible mask), area (its pixel count), iscrowd, ignore (visib_fract < 0.1)};
``categories`` {id = obj_id, name}. Instances without a visible pixel have no annotation, so annotations are not
one-to-one with scene_gt's list.

The toolkit's rule (calc_gt_coco.py): the box is the tight box of a mask with width x_max - x_min + 1 and height
y_max - y_min + 1 (its ``bbox_from_binary_mask``; scene_gt_info's ``bbox_visib`` has no + 1); ``amodal`` boxes
(scene_gt_coco.json, the toolkit's default) come from the full mask ``mask/``, ``modal`` boxes
(scene_gt_coco_modal.json) from ``mask_visib/``; the segmentation and the area are always those of ``mask_visib``;
``ignore`` is visib_fract < 0.1 (scene_gt_info) and ``iscrowd`` 0. An instance with an empty visible mask (or, amodal,
an empty full mask) gets no annotation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hccepose.bop._util import as_float, as_floats, as_int, get_field, read_json, require_dict, require_list, write_json
from hccepose.bop.detections import mask_to_rle
from hccepose.bop.errors import BopFormatError
from hccepose.core.deprecation import deprecated_alias

if TYPE_CHECKING:
    from hccepose.bop.dataset import BopScene

#: instances under this visible fraction are marked ``ignore`` (BOP 2024 rule)
COCO_IGNORE_BELOW = 0.1
#: the box types of BOP's COCO ground truth: boxes of the visible mask (modal) or of the full mask (amodal)
BOX_TYPES = ("modal", "amodal")


@dataclass(frozen=True)
class CocoImage:
    """One entry of ``images``."""

    id: int
    width: int
    height: int
    file_name: str


@dataclass
class CocoAnnotation:
    """One entry of ``annotations``; ``segmentation`` as stored (RLE dict, or polygons)."""

    id: int
    image_id: int
    category_id: int
    bbox: tuple[float, float, float, float]
    area: float
    iscrowd: int = 0
    ignore: bool = False
    segmentation: Any = None


@dataclass
class SceneGtCoco:
    """A parsed scene_gt_coco.json: images by id, annotations by image id, category ids."""

    images: dict[int, CocoImage] = field(default_factory=dict)
    annotations: dict[int, list[CocoAnnotation]] = field(default_factory=dict)
    category_ids: list[int] = field(default_factory=list)


def load_scene_gt_coco(path: str | Path) -> SceneGtCoco:
    """Read scene_gt_coco.json; a malformed entry raises BopFormatError naming the file, the list and the field."""
    where = str(path)
    data = require_dict(read_json(path), where)
    out = SceneGtCoco()
    for i, e in enumerate(require_list(data.get("categories", []), f"{where}: categories")):
        w = f"{where}: categories[{i}]"
        out.category_ids.append(as_int(get_field(e, "id", w), "id", w))
    for i, e in enumerate(require_list(get_field(data, "images", where), f"{where}: images")):
        w = f"{where}: images[{i}]"
        img = CocoImage(id=as_int(get_field(e, "id", w), "id", w), width=as_int(get_field(e, "width", w), "width", w),
                        height=as_int(get_field(e, "height", w), "height", w), file_name=str(e.get("file_name", "")))
        if img.id in out.images:
            raise BopFormatError(f"{w}: field 'id': image {img.id} is listed twice")
        out.images[img.id] = img
    for i, e in enumerate(require_list(get_field(data, "annotations", where), f"{where}: annotations")):
        w = f"{where}: annotations[{i}]"
        ann = CocoAnnotation(
            id=as_int(e.get("id", i), "id", w), image_id=as_int(get_field(e, "image_id", w), "image_id", w),
            category_id=as_int(get_field(e, "category_id", w), "category_id", w),
            bbox=tuple(float(v) for v in as_floats(get_field(e, "bbox", w), 4, "bbox", w)),  # type: ignore[arg-type]
            area=as_float(e.get("area", 0.0), "area", w), iscrowd=as_int(e.get("iscrowd", 0), "iscrowd", w),
            ignore=bool(e.get("ignore", False)), segmentation=e.get("segmentation"))
        out.annotations.setdefault(ann.image_id, []).append(ann)
    return out


def save_scene_gt_coco(path: str | Path, coco: SceneGtCoco) -> None:
    """Write scene_gt_coco.json (the fields calc_gt_coco.py writes; segmentations as given)."""
    anns = [a for im_id in sorted(coco.annotations) for a in coco.annotations[im_id]]
    write_json(path, {
        "categories": [{"id": int(c), "name": str(c), "supercategory": ""} for c in coco.category_ids],
        "images": [{"id": im.id, "width": im.width, "height": im.height, "file_name": im.file_name}
                   for im in sorted(coco.images.values(), key=lambda m: m.id)],
        "annotations": [{"id": int(a.id), "image_id": int(a.image_id), "category_id": int(a.category_id),
                         "bbox": [float(v) for v in a.bbox], "area": float(a.area), "iscrowd": int(a.iscrowd),
                         "ignore": bool(a.ignore), "segmentation": a.segmentation} for a in anns],
        "info": {"description": "hccepose"}, "licenses": [],
    })


def coco_mask_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """The toolkit's COCO box (x_min, y_min, x_max - x_min + 1, y_max - y_min + 1) of a bool (H, W) mask (ints,
    pixels: a single pixel is 1 x 1); None for an empty mask."""
    rows, cols = np.any(mask, axis=1), np.any(mask, axis=0)
    if not rows.any():
        return None
    ys, xs = np.flatnonzero(rows), np.flatnonzero(cols)
    return int(xs[0]), int(ys[0]), int(xs[-1] - xs[0] + 1), int(ys[-1] - ys[0] + 1)


def coco_gt_path(scene: BopScene, box_type: str) -> Path:
    """Where the toolkit keeps a scene's COCO ground truth of ``box_type``: scene_gt_coco[_CAM].json (amodal) or
    scene_gt_coco_modal[_CAM].json (modal)."""
    if box_type not in BOX_TYPES:
        raise ValueError(f"box type must be one of {BOX_TYPES}, got {box_type!r}")
    path = scene.gt_coco_path
    return path if box_type == "amodal" else path.with_name(path.name.replace("scene_gt_coco", "scene_gt_coco_modal"))


def annotations_from_masks(scene: BopScene, im_id: int, box_type: str,
                           ignore_below: float = COCO_IGNORE_BELOW) -> list[CocoAnnotation]:
    """The COCO annotations of one image built from its masks by calc_gt_coco.py's rule (see the module):
    ``id`` = the instance's index in scene_gt (gt_id), ``segmentation`` the compressed RLE of mask_visib."""
    if box_type not in BOX_TYPES:
        raise ValueError(f"box type must be one of {BOX_TYPES}, got {box_type!r}")
    out = []
    for gt_id, (gt, info) in enumerate(zip(scene.gt(im_id), scene.gt_info(im_id))):
        visib = scene.read_mask_visib(im_id, gt_id)
        area = int(visib.sum())
        if area < 1:
            continue
        box = coco_mask_box(scene.read_mask(im_id, gt_id) if box_type == "amodal" else visib)
        if box is None:
            continue
        out.append(CocoAnnotation(id=gt_id, image_id=im_id, category_id=int(gt.obj_id), bbox=box, area=float(area),
                                  iscrowd=0, ignore=bool(info.visib_fract < ignore_below),
                                  segmentation=mask_to_rle(visib)))
    return out


# the names before load_* / save_*, kept one release
write_scene_gt_coco = deprecated_alias(save_scene_gt_coco, "write_scene_gt_coco")
