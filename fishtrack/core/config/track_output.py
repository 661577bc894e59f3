"""Settings of ``fishtrack track``'s outputs: the annotated video, its codec probe, the PNG summary.

None of these change a tracked number; they decide how the track is shown. The tracker's own
settings live in the recognition config, the camera and fish prior in :mod:`.camera`.
"""

from __future__ import annotations

import dataclasses

__all__ = ["VideoCodec", "TrackOutputConfig", "BROWSER_CODECS"]


@dataclasses.dataclass(frozen=True)
class VideoCodec:
    """One way to write the annotated video.

    Attributes:
        fourcc: OpenCV's four-character code.
        suffix: file suffix of the container it goes in.
        browser_playable: whether current browsers play that codec in that container
            (H.264 in MP4 and VP8 in WebM: yes; Motion JPEG in AVI: no).
    """

    fourcc: str
    suffix: str
    browser_playable: bool


#: Codecs tried in order. H.264 first (plays everywhere); OpenCV's pip wheels have no H.264
#: encoder (licensing), so VP8 in WebM next: every browser but old Safari plays it, and
#: libvpx's VP8 encodes ~4x faster than its VP9 (46 vs 10 frames/s at 640x360, measured
#: with OpenCV 5.1 under load). MJPG in AVI last: every OpenCV build writes it, browsers
#: do not play it. When none opens, PNG frames are written instead.
BROWSER_CODECS: tuple[VideoCodec, ...] = (
    VideoCodec("avc1", ".mp4", True),
    VideoCodec("H264", ".mp4", True),
    VideoCodec("VP80", ".webm", True),
    VideoCodec("MJPG", ".avi", False),
)


@dataclasses.dataclass(frozen=True)
class TrackOutputConfig:
    """How ``fishtrack track`` draws and summarises a track.

    Attributes:
        codecs: codecs to try for the annotated video, in order (see ``BROWSER_CODECS``).
        probe_frames: frames written and read back to prove a codec works; a writer can
            open and still produce an unreadable file, so opening is not proof. Two frames
            are enough for the encoder to emit a packet; more only costs time.
        upscale_below_width: frames narrower than this are drawn at 2x so the caption stays
            legible (the same rule as ``fishtrack run``'s video).
        fallback_fps: the frame rate given to the annotated video of an image folder when
            neither the input nor ``--fps`` says one (time_s is then left empty).
        n_thumbnails: thumbnails in the PNG summary (evenly spaced over the processed
            frames; the first lost frame replaces one when there is one).
        thumbnail_width: their width in pixels.
        thumbnail_context: a thumbnail shows this many times the box's size around it
            (at least a third of the frame), so the fish is big enough to see.
        summary_dpi: resolution of the PNG summary.
        line_px: line thickness of the drawn box, pixels at the drawn scale.
    """

    codecs: tuple[VideoCodec, ...] = BROWSER_CODECS
    probe_frames: int = 2
    upscale_below_width: int = 400
    fallback_fps: float = 10.0
    n_thumbnails: int = 6
    thumbnail_width: int = 240
    thumbnail_context: float = 3.0
    summary_dpi: int = 90
    line_px: int = 2
