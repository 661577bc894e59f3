"""Label files a user can make: COCO JSON, CVAT XML (video and images), CSV.

References: bytes laid out by hand in this file (not by our writer); scikit-image's polygon
rasteriser for the masks; a Hypothesis round trip for the CSV; bad input must name the file
and the line or element.
"""

import math

import numpy as np
import pytest
import skimage.draw
from hypothesis import given, settings, strategies as st

from fishtrack.labels import (FishLabel, LabelError, Labels, labels_from_masks, rasterize,
                              read_coco, read_csv, read_cvat, read_labels, write_csv)

COCO = b"""{
  "images": [
    {"id": 1, "file_name": "frames/frame_000030.png", "width": 128, "height": 96},
    {"id": 2, "file_name": "x.png", "width": 128, "height": 96, "frame_index": 60},
    {"id": 7, "file_name": "empty.png", "width": 128, "height": 96}
  ],
  "annotations": [
    {"id": 1, "image_id": 1, "category_id": 3, "bbox": [10.5, 20, 30, 12]},
    {"id": 2, "image_id": 2, "category_id": 3,
     "segmentation": [[40, 10, 80, 10, 80, 30, 40, 30]]}
  ],
  "categories": [{"id": 3, "name": "cod"}]
}"""


def test_coco_boxes_polygons_and_negatives():
    lab = read_coco(COCO, "t.json")
    assert lab.indices == [7, 30, 60]  # 7: no digits in "empty" -> its id; no annotation
    assert lab.negatives == [7] and lab.positives == [30, 60]
    (a,) = lab.frames[30]
    assert a.box == (10.5, 20.0, 30.0, 12.0) and a.name == "cod" and a.polygon == ()
    assert a.centre == (25.5, 26.0)
    (b,) = lab.frames[60]
    assert b.box == (40.0, 10.0, 40.0, 20.0)  # from the polygon
    assert b.centre == pytest.approx((60.0, 20.0))  # area centroid of the rectangle


def test_coco_errors_name_file_and_path():
    with pytest.raises(LabelError, match=r"t\.json: annotations\[0\]: image_id 9"):
        read_coco(b'{"images": [{"id": 1}], "annotations": [{"image_id": 9, "bbox": [0,0,1,1]}]}',
                  "t.json")
    with pytest.raises(LabelError, match=r"t\.json: annotations\[0\]: box width and height"):
        read_coco(b'{"images": [{"id": 1}], "annotations": [{"image_id": 1, "bbox": [0,0,0,1]}]}',
                  "t.json")
    with pytest.raises(LabelError, match=r"t\.json: not JSON: line 1"):
        read_coco(b'{"images": [', "t.json")
    with pytest.raises(LabelError, match=r"images\[0\]: an image needs an 'id'"):
        read_coco(b'{"images": [{"file_name": "a.png"}]}', "t.json")


CVAT_VIDEO = b"""<?xml version="1.0" encoding="utf-8"?>
<annotations>
  <version>1.1</version>
  <meta><task><size>100</size><mode>interpolation</mode></task></meta>
  <track id="0" label="fish" source="manual">
    <box frame="0" outside="0" occluded="0" keyframe="1" xtl="10.00" ytl="20.00" xbr="50.00" ybr="40.00" z_order="0"></box>
    <box frame="5" outside="0" occluded="0" keyframe="1" xtl="12.50" ytl="21.00" xbr="52.50" ybr="41.00" z_order="0"></box>
    <box frame="9" outside="1" occluded="0" keyframe="1" xtl="12.50" ytl="21.00" xbr="52.50" ybr="41.00" z_order="0"></box>
  </track>
</annotations>"""

CVAT_IMAGES = b"""<?xml version="1.0" encoding="utf-8"?>
<annotations>
  <version>1.1</version>
  <image id="3" name="frame_000003.png" width="128" height="96">
    <box label="fish" occluded="0" xtl="1" ytl="2" xbr="11" ybr="22"></box>
  </image>
  <image id="4" name="frame_000004.png" width="128" height="96">
    <polygon label="fish" occluded="0" points="10.0,10.0;30.0,10.0;30.0,20.0;10.0,20.0"></polygon>
  </image>
  <image id="5" name="frame_000005.png" width="128" height="96"></image>
</annotations>"""


def test_cvat_video_tracks_and_outside_frames():
    lab = read_cvat(CVAT_VIDEO, "v.xml")
    assert lab.indices == [0, 5, 9] and lab.negatives == [9]
    assert lab.frames[5][0].box == (12.5, 21.0, 40.0, 20.0)


def test_cvat_images_boxes_polygons_and_negatives():
    lab = read_cvat(CVAT_IMAGES, "i.xml")
    assert lab.indices == [3, 4, 5] and lab.negatives == [5]
    assert lab.frames[3][0].box == (1.0, 2.0, 10.0, 20.0)
    p = lab.frames[4][0]
    assert p.polygon[0] == (10.0, 10.0) and p.box == (10.0, 10.0, 20.0, 10.0)


def test_cvat_errors_name_the_element():
    bad = CVAT_VIDEO.replace(b'xtl="12.50"', b'xtl="abc"', 1)
    with pytest.raises(LabelError, match=r"v\.xml: track\[0\]/box\[1\]: attribute xtl='abc'"):
        read_cvat(bad, "v.xml")
    bad = CVAT_IMAGES.replace(b'points="10.0,10.0;30.0,10.0;30.0,20.0;10.0,20.0"', b'points="1,2;3,4"')
    with pytest.raises(LabelError, match=r"i\.xml: image id=4/polygon\[0\]: a polygon needs >= 3"):
        read_cvat(bad, "i.xml")
    with pytest.raises(LabelError, match=r"v\.xml: not XML"):
        read_cvat(b"<annotations><track>", "v.xml")


def test_csv_hand_written_rows_and_negatives():
    text = "frame,x,y,w,h,label\n0,1,2,3,4,fish\n0,10,20,5,6,\n12,,,,,\n"
    lab = read_csv(text, "l.csv")
    assert lab.indices == [0, 12] and lab.negatives == [12] and len(lab.frames[0]) == 2
    assert lab.frames[0][1] == FishLabel((10.0, 20.0, 5.0, 6.0), (), "fish")


@pytest.mark.parametrize("text, where", [
    ("frame,x,y,w\n0,1,2,3\n", r"line 1: header lacks columns \['h'\]"),
    ("frame,x,y,w,h\n0,1,2,3,4\n1,a,2,3,4\n", r"line 3: box needs 4 numbers"),
    ("frame,x,y,w,h\n-1,1,2,3,4\n", r"line 2: frame '-1'"),
    ("frame,x,y,w,h\n0,1,2,0,4\n", r"line 2: box width and height must be > 0"),
    ("frame,x,y,w,h\n0,1,2,nan,4\n", r"line 2: box .* is not finite"),
    ("", r"empty file"),
])
def test_csv_errors_name_file_and_line(text, where):
    with pytest.raises(LabelError, match=r"l\.csv: " + where):
        read_csv(text, "l.csv")


_coord = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)
_size = st.floats(1e-3, 1e4, allow_nan=False, allow_infinity=False)
_fish = st.builds(lambda x, y, w, h, n: FishLabel((x, y, w, h), (), n), _coord, _coord, _size,
                  _size, st.sampled_from(["fish", "cod", "salmon"]))


@settings(max_examples=60, deadline=None)
@given(st.dictionaries(st.integers(0, 10**6), st.lists(_fish, max_size=3).map(tuple),
                       min_size=1, max_size=8))
def test_csv_round_trip(frames):
    lab = Labels(frames, "gen")
    back = read_csv(write_csv(lab), "gen.csv")
    assert back.frames == frames


@settings(max_examples=40, deadline=None)
@given(st.lists(st.text(alphabet="0123456789,.-ab \n", max_size=30), min_size=1, max_size=5))
def test_csv_garbage_raises_only_label_errors(rows):
    text = "frame,x,y,w,h\n" + "\n".join(rows)
    try:
        read_csv(text, "g.csv")
    except LabelError as exc:
        assert str(exc).startswith("g.csv")


def test_read_labels_by_suffix_and_unknown_suffix(tmp_path):
    (tmp_path / "a.json").write_bytes(COCO)
    (tmp_path / "b.xml").write_bytes(CVAT_IMAGES)
    (tmp_path / "c.csv").write_text("frame,x,y,w,h\n3,1,1,2,2\n")
    assert read_labels(tmp_path / "a.json").positives == [30, 60]
    assert read_labels(tmp_path / "b.xml").negatives == [5]
    assert read_labels(tmp_path / "c.csv").indices == [3]
    (tmp_path / "d.txt").write_text("")
    with pytest.raises(LabelError, match=r"d\.txt: unknown label format"):
        read_labels(tmp_path / "d.txt")
    with pytest.raises(LabelError, match=r"nope\.csv: cannot read"):
        read_labels(tmp_path / "nope.csv")


def test_rasterize_matches_scikit_image_and_boxes():
    poly = ((10.0, 5.0), (60.0, 12.0), (40.0, 40.0), (12.0, 30.0))
    ours = rasterize((FishLabel((10, 5, 50, 35), poly),), 48, 64)
    ref = np.zeros((48, 64), bool)
    rr, cc = skimage.draw.polygon([p[1] for p in poly], [p[0] for p in poly], (48, 64))
    ref[rr, cc] = True
    # OpenCV fills the boundary pixels, scikit-image only the interior: they differ on the
    # one-pixel rim alone.
    import scipy.ndimage as ndi

    assert (ref & ~ours).sum() <= 0.01 * ref.sum()
    assert not (ours & ~ndi.binary_dilation(ref, iterations=1)).any()
    box = rasterize((FishLabel((2.0, 3.0, 4.0, 5.0)),), 16, 16)
    assert box.sum() == 20 and box[3:8, 2:6].all()


def test_labels_from_masks_boxes_and_negatives():
    m = np.zeros((3, 20, 30), bool)
    m[0, 4:9, 5:15] = True
    m[2, 0:3, 0:2] = True
    lab = labels_from_masks(m, [10, 11, 12], points=np.array([[7, 6], [0, 0], [1, 1]]))
    assert lab.negatives == [11]
    f = lab.frames[10][0]
    assert f.box == (5.0, 4.0, 10.0, 5.0) and f.centre == (7.0, 6.0)
    assert math.isclose(rasterize(lab.frames[10], 20, 30).sum(), m[0].sum(), rel_tol=0.2)
