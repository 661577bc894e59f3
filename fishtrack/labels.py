"""Fish labels a user can make: boxes or polygons on a handful of frames.

Three formats are read into one :class:`Labels` (frame index → the fish drawn on that frame;
an empty tuple is a labelled negative, a frame the user says shows no fish):

* **COCO JSON** (``images``, ``annotations`` with ``bbox`` [x, y, w, h] and optional
  ``segmentation`` polygons [[x0, y0, x1, y1, ...], ...]). An image's frame index is its
  ``frame_index`` key when present (what ``fishtrack label`` writes), else the last run of
  digits in its ``file_name`` (``frame_000030.png``, CVAT's COCO export), else its ``id``.
  An image with no annotation is a negative.
* **CVAT XML** (CVAT for video 1.1: ``<track><box frame=.. xtl ytl xbr ybr outside=..>``;
  CVAT for images 1.1: ``<image id=..><box/><polygon points="x,y;x,y"/></image>``). A track's
  box with ``outside="1"`` says the fish left the frame: that frame is a negative unless
  another track has a box there. An ``<image>`` with no shape is a negative.
* **CSV** with a header ``frame,x,y,w,h[,label]``; a row whose x, y, w, h are all empty is a
  negative frame.

Malformed input raises :class:`LabelError` (a ``ValueError``) naming the file and the line
(CSV), element (XML) or JSON path. Synthetic dives have exact labels
(:func:`labels_from_masks` on ``truth_masks.npz``).
"""

from __future__ import annotations

import csv
import io
import json
import math
import pathlib
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np

__all__ = ["LabelError", "FishLabel", "Labels", "read_labels", "read_coco", "read_cvat",
           "read_csv", "write_csv", "write_coco_template", "labels_from_masks", "rasterize"]


class LabelError(ValueError):
    """A label file that cannot be read; the message names the file and where."""


@dataclass(frozen=True)
class FishLabel:
    """One fish drawn on one frame.

    Attributes:
        box: (x, y, w, h) in pixels, x right and y down from the top-left corner, w, h > 0.
        polygon: ((x, y), ...) outline in pixels, or () when only the box was drawn.
        name: the label's category (free text; "fish" by default).
        point: the fish position (x, y) where it is known exactly (a synthetic dive's body
            centre), else None.
    """

    box: tuple[float, float, float, float]
    polygon: tuple[tuple[float, float], ...] = ()
    name: str = "fish"
    point: tuple[float, float] | None = None

    @property
    def centre(self) -> tuple[float, float]:
        """The fish position (x, y): ``point`` if given, else the polygon's area centroid,
        else the box centre."""
        if self.point is not None:
            return (float(self.point[0]), float(self.point[1]))
        if len(self.polygon) >= 3:
            p = np.asarray(self.polygon, np.float64)
            x, y = p[:, 0], p[:, 1]
            xn, yn = np.roll(x, -1), np.roll(y, -1)
            cross = x * yn - xn * y
            a = cross.sum() / 2.0
            if abs(a) > 1e-9:
                return (float(((x + xn) * cross).sum() / (6 * a)),
                        float(((y + yn) * cross).sum() / (6 * a)))
        x, y, w, h = self.box
        return (x + w / 2.0, y + h / 2.0)


@dataclass(frozen=True)
class Labels:
    """Labelled frames: ``frames[i]`` is the tuple of fish on frame i (() = no fish).

    Attributes:
        frames: frame index → fish labels, for the labelled frames only.
        source: where they came from (a path, or a description), for messages.
    """

    frames: dict[int, tuple[FishLabel, ...]] = field(default_factory=dict)
    source: str = ""

    @property
    def indices(self) -> list[int]:
        """The labelled frame indices, ascending."""
        return sorted(self.frames)

    @property
    def positives(self) -> list[int]:
        return [i for i in self.indices if self.frames[i]]

    @property
    def negatives(self) -> list[int]:
        return [i for i in self.indices if not self.frames[i]]


def _box_ok(box, where: str) -> tuple[float, float, float, float]:
    try:
        x, y, w, h = (float(v) for v in box)
    except (TypeError, ValueError) as exc:
        raise LabelError(f"{where}: box needs 4 numbers x, y, w, h, got {box!r}") from exc
    if not all(math.isfinite(v) for v in (x, y, w, h)):
        raise LabelError(f"{where}: box {box!r} is not finite")
    if w <= 0 or h <= 0:
        raise LabelError(f"{where}: box width and height must be > 0, got w={w}, h={h}")
    return (x, y, w, h)


def _poly_box(poly) -> tuple[float, float, float, float]:
    p = np.asarray(poly, np.float64)
    x0, y0 = p.min(axis=0)
    x1, y1 = p.max(axis=0)
    return (float(x0), float(y0), float(max(x1 - x0, 1e-6)), float(max(y1 - y0, 1e-6)))


def _add(frames: dict, index: int, fish: FishLabel | None) -> None:
    cur = frames.setdefault(int(index), ())
    if fish is not None:
        frames[int(index)] = cur + (fish,)


# --- COCO ---------------------------------------------------------------------------------

_DIGITS = re.compile(r"(\d+)(?!.*\d)")


def _coco_frame(img: dict, where: str) -> int:
    if "frame_index" in img:
        v = img["frame_index"]
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise LabelError(f"{where}: frame_index must be an int >= 0, got {v!r}")
        return v
    name = img.get("file_name")
    if isinstance(name, str):
        m = _DIGITS.search(pathlib.PurePath(name).stem)
        if m:
            return int(m.group(1))
    v = img.get("id")
    if isinstance(v, int) and not isinstance(v, bool) and v >= 0:
        return v
    raise LabelError(f"{where}: no frame index (frame_index, digits in file_name, or id)")


def read_coco(text: str | bytes, source: str = "<coco>") -> Labels:
    """Read COCO JSON (see the module docstring).

    Raises:
        LabelError: invalid JSON, missing ``images``, an annotation of an unknown image, a
            bad box or polygon — naming ``source`` and the JSON path (``annotations[3]``).
    """
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise LabelError(f"{source}: not JSON: line {exc.lineno} column {exc.colno}: "
                         f"{exc.msg}") from exc
    if not isinstance(doc, dict) or not isinstance(doc.get("images"), list):
        raise LabelError(f"{source}: a COCO file needs an 'images' list")
    anns = doc.get("annotations", [])
    if not isinstance(anns, list):
        raise LabelError(f"{source}: 'annotations' must be a list")
    cats = {c.get("id"): str(c.get("name", "fish")) for c in doc.get("categories", [])
            if isinstance(c, dict)}
    frames: dict[int, tuple[FishLabel, ...]] = {}
    by_id: dict = {}
    for i, img in enumerate(doc["images"]):
        where = f"{source}: images[{i}]"
        if not isinstance(img, dict) or "id" not in img:
            raise LabelError(f"{where}: an image needs an 'id'")
        by_id[img["id"]] = _coco_frame(img, where)
        _add(frames, by_id[img["id"]], None)
    for i, ann in enumerate(anns):
        where = f"{source}: annotations[{i}]"
        if not isinstance(ann, dict):
            raise LabelError(f"{where}: not an object")
        if ann.get("image_id") not in by_id:
            raise LabelError(f"{where}: image_id {ann.get('image_id')!r} is not in 'images'")
        polygon: tuple = ()
        seg = ann.get("segmentation")
        if isinstance(seg, list) and seg:
            flat = seg[0] if isinstance(seg[0], list) else seg
            try:
                pts = [float(v) for v in flat]
            except (TypeError, ValueError) as exc:
                raise LabelError(f"{where}: segmentation must hold numbers") from exc
            if len(pts) < 6 or len(pts) % 2:
                raise LabelError(f"{where}: a polygon needs >= 3 (x, y) pairs, got "
                                 f"{len(pts)} numbers")
            polygon = tuple(zip(pts[0::2], pts[1::2]))
        elif seg not in (None, [], {}):
            raise LabelError(f"{where}: only polygon segmentations are read (RLE is not)")
        if "bbox" in ann:
            box = _box_ok(ann["bbox"], where)
        elif polygon:
            box = _poly_box(polygon)
        else:
            raise LabelError(f"{where}: an annotation needs a 'bbox' or a polygon")
        _add(frames, by_id[ann["image_id"]],
             FishLabel(box, polygon, cats.get(ann.get("category_id"), "fish")))
    return Labels(frames, source)


def write_coco_template(path: str | pathlib.Path, frames: dict[int, str], size: tuple[int, int],
                        video: str = "") -> pathlib.Path:
    """Write a COCO file listing ``frames`` (index → PNG file name), no annotations yet.

    The user draws boxes or polygons in any COCO tool (or adds ``annotations`` by hand);
    a frame left without one is a labelled negative.
    """
    w, h = size
    doc = {
        "info": {"description": f"fishtrack label template for {video}",
                 "note": "add one annotation (bbox [x, y, w, h] and/or segmentation polygon) "
                         "per fish; an image with no annotation means 'no fish in this frame'"},
        "images": [{"id": k + 1, "file_name": name, "width": int(w), "height": int(h),
                    "frame_index": int(i)} for k, (i, name) in enumerate(sorted(frames.items()))],
        "annotations": [],
        "categories": [{"id": 1, "name": "fish"}],
    }
    path = pathlib.Path(path)
    path.write_text(json.dumps(doc, indent=2) + "\n")
    return path


# --- CVAT ---------------------------------------------------------------------------------

def _attr_float(el: ET.Element, name: str, where: str) -> float:
    v = el.get(name)
    try:
        f = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise LabelError(f"{where}: attribute {name}={v!r} is not a number") from exc
    if not math.isfinite(f):
        raise LabelError(f"{where}: attribute {name}={v!r} is not finite")
    return f


def _cvat_box(el: ET.Element, where: str) -> tuple[float, float, float, float]:
    xtl, ytl, xbr, ybr = (_attr_float(el, n, where) for n in ("xtl", "ytl", "xbr", "ybr"))
    return _box_ok((xtl, ytl, xbr - xtl, ybr - ytl), where)


def _cvat_points(el: ET.Element, where: str) -> tuple[tuple[float, float], ...]:
    raw = el.get("points", "")
    try:
        pts = tuple((float(a), float(b)) for a, b in (p.split(",") for p in raw.split(";") if p))
    except ValueError as exc:
        raise LabelError(f"{where}: points {raw!r} must be 'x,y;x,y;...'") from exc
    if len(pts) < 3:
        raise LabelError(f"{where}: a polygon needs >= 3 points, got {len(pts)}")
    return pts


def read_cvat(text: str | bytes, source: str = "<cvat>") -> Labels:
    """Read CVAT XML, for video (``<track>``) or for images (``<image>``).

    Raises:
        LabelError: not XML, or a shape with missing or bad attributes — naming ``source``
            and the element (``track[0]/box[2]``, ``image id=5/polygon[0]``).
    """
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise LabelError(f"{source}: not XML: {exc}") from exc
    frames: dict[int, tuple[FishLabel, ...]] = {}
    for ti, track in enumerate(root.iter("track")):
        name = track.get("label", "fish")
        for bi, box in enumerate(track.findall("box")):
            where = f"{source}: track[{ti}]/box[{bi}]"
            fr = box.get("frame")
            if fr is None or not fr.isdigit():
                raise LabelError(f"{where}: frame={fr!r} must be an int >= 0")
            if box.get("outside", "0") == "1":
                _add(frames, int(fr), None)
            else:
                _add(frames, int(fr), FishLabel(_cvat_box(box, where), (), name))
        for pi, poly in enumerate(track.findall("polygon")):
            where = f"{source}: track[{ti}]/polygon[{pi}]"
            fr = poly.get("frame")
            if fr is None or not fr.isdigit():
                raise LabelError(f"{where}: frame={fr!r} must be an int >= 0")
            if poly.get("outside", "0") == "1":
                _add(frames, int(fr), None)
            else:
                pts = _cvat_points(poly, where)
                _add(frames, int(fr), FishLabel(_poly_box(pts), pts, name))
    for img in root.iter("image"):
        iid = img.get("id")
        if iid is None or not iid.isdigit():
            raise LabelError(f"{source}: image id={iid!r} must be an int >= 0")
        idx = int(iid)
        _add(frames, idx, None)
        for bi, box in enumerate(img.findall("box")):
            where = f"{source}: image id={iid}/box[{bi}]"
            _add(frames, idx, FishLabel(_cvat_box(box, where), (), box.get("label", "fish")))
        for pi, poly in enumerate(img.findall("polygon")):
            where = f"{source}: image id={iid}/polygon[{pi}]"
            pts = _cvat_points(poly, where)
            _add(frames, idx, FishLabel(_poly_box(pts), pts, poly.get("label", "fish")))
    if not frames:
        raise LabelError(f"{source}: no <track> box or <image> element found")
    return Labels(frames, source)


# --- CSV ----------------------------------------------------------------------------------

CSV_COLUMNS = ("frame", "x", "y", "w", "h")


def read_csv(text: str, source: str = "<csv>") -> Labels:
    """Read ``frame,x,y,w,h[,label]`` rows (header required; empty x..h = a negative frame).

    Raises:
        LabelError: a missing column, a bad number, a negative frame index or a box of zero
            size — naming ``source`` and the line number (1 = the header).
    """
    reader = csv.reader(io.StringIO(text))
    try:
        header = [c.strip().lower() for c in next(reader)]
    except StopIteration:
        raise LabelError(f"{source}: empty file (need a header frame,x,y,w,h[,label])") from None
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
        raise LabelError(f"{source}: line 1: header lacks columns {missing} "
                         f"(need frame,x,y,w,h[,label])")
    col = {c: header.index(c) for c in header}
    frames: dict[int, tuple[FishLabel, ...]] = {}
    for row in reader:
        line = reader.line_num
        if not row or all(not c.strip() for c in row):
            continue
        where = f"{source}: line {line}"
        if len(row) < len(header) - ("label" in header):
            raise LabelError(f"{where}: {len(row)} fields, the header has {len(header)}")
        fr = row[col["frame"]].strip()
        if not fr.isdigit():
            raise LabelError(f"{where}: frame {fr!r} must be an int >= 0")
        vals = [row[col[c]].strip() for c in ("x", "y", "w", "h")]
        if all(v == "" for v in vals):
            _add(frames, int(fr), None)
            continue
        name = row[col["label"]].strip() if "label" in col and col["label"] < len(row) else ""
        _add(frames, int(fr), FishLabel(_box_ok(vals, where), (), name or "fish"))
    if not frames:
        raise LabelError(f"{source}: no label rows")
    return Labels(frames, source)


def write_csv(labels: Labels) -> str:
    """``labels`` as CSV text that :func:`read_csv` reads back (boxes only, full precision)."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow([*CSV_COLUMNS, "label"])
    for i in labels.indices:
        if not labels.frames[i]:
            w.writerow([i, "", "", "", "", ""])
        for f in labels.frames[i]:
            w.writerow([i, *(repr(float(v)) for v in f.box), f.name])
    return out.getvalue()


# --- entry points -------------------------------------------------------------------------

def read_labels(path: str | pathlib.Path) -> Labels:
    """Read a label file by its suffix: ``.json`` COCO, ``.xml`` CVAT, ``.csv`` CSV.

    Raises:
        LabelError: an unknown suffix, an unreadable file, or the format's errors.
    """
    path = pathlib.Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise LabelError(f"{path}: cannot read labels: {exc}") from exc
    suffix = path.suffix.lower()
    if suffix == ".json":
        return read_coco(data, str(path))
    if suffix == ".xml":
        return read_cvat(data, str(path))
    if suffix == ".csv":
        try:
            text = data.decode("utf-8-sig")
        except UnicodeDecodeError as exc:
            raise LabelError(f"{path}: not UTF-8 text at byte {exc.start}") from exc
        return read_csv(text, str(path))
    raise LabelError(f"{path}: unknown label format {suffix!r} (use .json COCO, .xml CVAT "
                     "or .csv frame,x,y,w,h[,label])")


def labels_from_masks(masks: np.ndarray, indices=None, source: str = "truth masks",
                      points=None) -> Labels:
    """Exact labels from (N, H, W) fish masks (a synthetic dive's ``truth_masks.npz``).

    A frame's box is its mask's bounding box; its polygon the outer contour of the mask's
    largest connected part (OpenCV ``findContours``); ``points`` (N, 2) the known fish
    positions, if any. Empty masks are negatives.
    """
    import cv2

    masks = np.asarray(masks, bool)
    idx = range(masks.shape[0]) if indices is None else indices
    frames: dict[int, tuple[FishLabel, ...]] = {}
    for k, i in enumerate(idx):
        m = masks[k]
        if not m.any():
            frames[int(i)] = ()
            continue
        ys, xs = np.nonzero(m)
        box = (float(xs.min()), float(ys.min()), float(xs.max() - xs.min() + 1),
               float(ys.max() - ys.min() + 1))
        cs, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        c = max(cs, key=cv2.contourArea)[:, 0, :]
        poly = tuple((float(x), float(y)) for x, y in c) if len(c) >= 3 else ()
        pt = None if points is None else (float(points[k][0]), float(points[k][1]))
        frames[int(i)] = (FishLabel(box, poly, "fish", pt),)
    return Labels(frames, source)


def rasterize(fish: tuple[FishLabel, ...], height: int, width: int) -> np.ndarray:
    """(H, W) bool mask of the labelled fish: polygons filled (OpenCV), else the boxes."""
    import cv2

    out = np.zeros((height, width), np.uint8)
    for f in fish:
        if len(f.polygon) >= 3:
            pts = np.round(np.asarray(f.polygon, np.float64)).astype(np.int32)
            cv2.fillPoly(out, [pts], 1)
        else:
            x, y, w, h = f.box
            x0, y0 = max(int(math.floor(x)), 0), max(int(math.floor(y)), 0)
            x1, y1 = min(int(math.ceil(x + w)), width), min(int(math.ceil(y + h)), height)
            out[y0:y1, x0:x1] = 1
    return out.astype(bool)
