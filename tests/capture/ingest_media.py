"""Small real media for the ingest tests: videos encoded with PyAV, tag photos, session folders.

Videos are tiny (a few hundred pixels, tens of frames) so the suite stays fast on two shared cores.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import yaml

from capture.session import Consent, SessionInfo, write_session_info, write_takes_table
from protocols import load_protocol, parse_protocol, plan_takes

FACES = ("fr_obama-1080p.jpg", "skimage_astronaut.png")


def encode_video(
    path: Path,
    frames: Iterable[np.ndarray],
    *,
    fps: float = 30,
    codec: str = "h264",
    rotation_deg: int = 0,
    mirrored: bool = False,
    times_s: list[float] | None = None,
    faststart: bool = False,
    gop: int | None = None,
) -> Path:
    """Encode RGB uint8 frames; ``codec`` h264 (yuv420p) or hevc10 (Main10, HLG-tagged like an iPhone).

    ``times_s`` gives explicit presentation times (variable frame rate); ``rotation_deg`` writes a display
    matrix as phones do for portrait takes, ``mirrored`` one that also flips the picture left to right; ``faststart`` puts the index before the media; ``gop`` puts
    a keyframe every that many frames, with B-frames in between (HEVC: open GOPs, whose leading B-frames
    come after their keyframe in the stream and before it on screen), as phone encoders do.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    container = av.open(str(path), "w", options={"movflags": "faststart"} if faststart else None)
    rate = Fraction(fps).limit_denominator(1001)
    if codec == "h264":
        stream = container.add_stream("libx264", rate=rate)
        stream.pix_fmt = "yuv420p"
        stream.options = {"preset": "ultrafast", "crf": "18"}
        if gop:
            stream.options = {
                "preset": "veryfast",
                "crf": "18",
                "x264-params": f"keyint={gop}:min-keyint={gop}:scenecut=0:bframes=3",
            }
    elif codec == "hevc10":
        stream = container.add_stream("libx265", rate=rate)
        stream.pix_fmt = "yuv420p10le"
        # Without a GOP asked for, no B-frames: FFmpeg's libx265 wrapper then gives a 2-frame take's first packet
        # an uninitialised dts now and then (5 of 60 encodes here), which the MP4 muxer refuses with
        # "Not yet implemented in FFmpeg, patches welcome"; 0 of 60 without B-frames, or from 3 frames up
        gop_params = (
            f":keyint={gop}:min-keyint={gop}:scenecut=0:bframes=3:open-gop=1" if gop else ":bframes=0"
        )
        stream.options = {"preset": "ultrafast", "crf": "18", "x265-params": "log-level=error" + gop_params}
        cc = stream.codec_context
        cc.color_primaries = 9  # BT.2020
        cc.color_trc = 18  # ARIB STD-B67 (HLG)
        cc.colorspace = 9  # BT.2020 non-constant luminance
    else:
        raise ValueError(codec)
    if times_s is not None:
        stream.codec_context.time_base = Fraction(1, 600)
        stream.time_base = Fraction(1, 600)
    if rotation_deg or mirrored:
        stream.set_display_rotation(rotation_deg, hflip=mirrored)
    first = True
    for i, rgb in enumerate(frames):
        if first:
            stream.height, stream.width = rgb.shape[:2]
            first = False
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        if times_s is not None:
            frame.pts = round(times_s[i] * 600)
            frame.time_base = Fraction(1, 600)
        for packet in stream.encode(frame):
            container.mux(packet)
    for packet in stream.encode():
        container.mux(packet)
    container.close()
    return path


def load_face(shared_data: Path, name: str = FACES[0]) -> np.ndarray:
    bgr = cv2.imread(str(shared_data / "faces" / name), cv2.IMREAD_COLOR)
    assert bgr is not None, name
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def face_scene(shared_data: Path, width: int = 640, height: int = 360) -> tuple[np.ndarray, float]:
    """The Obama portrait cut and scaled so its face fills a small frame; returns (rgb, scale).

    The crop is centred between the eyes (about (1000, 213) in the 1080p photo), inter-ocular about 80 px.
    """
    rgb = load_face(shared_data)
    scale = 0.75 * height / 360
    cw, ch = width / scale, height / scale
    x0, y0 = 1000 - cw / 2, 213 - ch * 0.4
    M = np.array([[scale, 0, -x0 * scale], [0, scale, -y0 * scale]])
    return cv2.warpAffine(rgb, M, (width, height), flags=cv2.INTER_AREA, borderMode=cv2.BORDER_REFLECT), scale


def shift_of(i: int) -> tuple[float, float]:
    """The known sub-pixel motion of frame ``i`` in the moving-face videos (pixels, display orientation)."""
    return 3.0 * np.sin(i / 4.0), 0.4 * i


def moving_frames(base: np.ndarray, n: int, shift: Callable[[int], tuple[float, float]] = shift_of):
    for i in range(n):
        dx, dy = shift(i)
        M = np.float32([[1, 0, dx], [0, 1, dy]])
        yield cv2.warpAffine(
            base, M, (base.shape[1], base.shape[0]), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
        )


def truncate(path: Path, keep_fraction: float) -> Path:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep_fraction)])
    return path


# ----------------------------------------------------------------------------- AprilTag photos

TEST_K = np.array([[900.0, 0, 639.5], [0, 900.0, 479.5], [0, 0, 1]])
TEST_PHOTO_SIZE = (1280, 960)


def tag_image(tag_id: int, side_px: int) -> np.ndarray:
    """tag36h11 ``tag_id`` (with its white quiet zone) in libapriltag's orientation, uint8."""
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    img = np.rot90(cv2.aruco.generateImageMarker(d, tag_id, side_px, borderBits=1), 2)
    return np.pad(img, side_px // 8, constant_values=255)


def tag_photo(
    tags: list[tuple[int, float, float, float]],
    size: tuple[int, int] = TEST_PHOTO_SIZE,
    background: int = 110,
) -> np.ndarray:
    """A grey photo with flat tags pasted at (id, centre_x, centre_y, side_px); black border side_px wide."""
    w, h = size
    img = np.full((h, w), background, np.uint8)
    for tag_id, cx, cy, side in tags:
        inner = int(round(side))
        tile = tag_image(tag_id, inner)
        pad = inner // 8
        x0, y0 = int(round(cx - inner / 2)) - pad, int(round(cy - inner / 2)) - pad
        xs0, ys0 = max(0, -x0), max(0, -y0)
        xs1, ys1 = min(tile.shape[1], w - x0), min(tile.shape[0], h - y0)
        img[y0 + ys0 : y0 + ys1, x0 + xs0 : x0 + xs1] = tile[ys0:ys1, xs0:xs1]
    return img


def posed_tag_photo(
    tag_id: int, size_m: float, R_cam_tag: np.ndarray, t_cam_tag: np.ndarray, K: np.ndarray = TEST_K
) -> np.ndarray:
    """A perspective photo of a tag (libapriltag frame: x right, y down, z into the screen) on a white screen."""
    w, h = TEST_PHOTO_SIZE
    n = 512
    tile = tag_image(tag_id, n).astype(np.float32)  # n * 1.25 px with the quiet zone
    side_tile = tile.shape[0]
    m_per_px = size_m / n
    half = side_tile / 2
    # tile pixel (u, v) centre -> tag plane point ((u - half + 0.5) m, (v - half + 0.5) m, 0)
    A = np.array([[m_per_px, 0, (0.5 - half) * m_per_px], [0, m_per_px, (0.5 - half) * m_per_px], [0, 0, 1]])
    H = K @ np.column_stack([R_cam_tag[:, 0], R_cam_tag[:, 1], t_cam_tag]) @ A
    k = 3  # supersample for clean edges
    S = np.array([[k, 0, (k - 1) / 2], [0, k, (k - 1) / 2], [0, 0, 1]])
    fine = cv2.warpPerspective(tile, S @ H, (w * k, h * k), flags=cv2.INTER_LINEAR, borderValue=200.0)
    img = cv2.resize(fine, (w, h), interpolation=cv2.INTER_AREA)
    return np.clip(img, 0, 255).astype(np.uint8)


def rotation_xyz(rx_deg: float, ry_deg: float, rz_deg: float) -> np.ndarray:
    rx, ry, rz = np.radians([rx_deg, ry_deg, rz_deg])
    Rx = np.array([[1, 0, 0], [0, np.cos(rx), -np.sin(rx)], [0, np.sin(rx), np.cos(rx)]])
    Ry = np.array([[np.cos(ry), 0, np.sin(ry)], [0, 1, 0], [-np.sin(ry), 0, np.cos(ry)]])
    Rz = np.array([[np.cos(rz), -np.sin(rz), 0], [np.sin(rz), np.cos(rz), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def write_png(path: Path, grey: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), grey)
    return path


# ----------------------------------------------------------------------------- session folders


def small_protocol_yaml(
    width: int = 640, height: int = 360, fps: float = 30, min_duration_s: float = 0.5
) -> str:
    """The demo protocol's YAML with a take spec for tiny test videos (same name and version)."""
    raw = yaml.safe_load(Path(load_protocol("demo").source).read_text())
    raw["take"].update(width=width, height=height, fps=fps, min_duration_s=min_duration_s)
    return yaml.safe_dump(raw, sort_keys=False)


def small_protocol(**kw: float):
    """The demo protocol with a take spec for tiny test videos (same name and version, so sessions match)."""
    return parse_protocol(yaml.safe_load(small_protocol_yaml(**kw)), source="demo (test take spec)")


def make_session(
    root: Path,
    videos: dict[str, Path | None],
    photos: dict[str, Path | None],
    *,
    subject: str = "S01",
    consent: bool = True,
    K: np.ndarray = TEST_K,
    photo_size: tuple[int, int] = TEST_PHOTO_SIZE,
) -> Path:
    """A session folder for the demo protocol's field D2 with the given take ids -> media files.

    Files are copied in; a None video or photo is listed in takes.csv but left missing.
    """
    root.mkdir(parents=True, exist_ok=True)
    info = SessionInfo(
        session_id=f"{subject}-D2",
        subject=subject,
        height_m=1.75,
        field="D2",
        protocol_name="demo",
        protocol_version=load_protocol("demo").version,
        phone_model="test-phone",
        calibration="calibration/camera.yaml",
        consent=Consent(consent, "F-1" if consent else "", "2026-12-01"),
    )
    write_session_info(root, info)
    cal = {
        "width": photo_size[0],
        "height": photo_size[1],
        "K": np.asarray(K).tolist(),
        "distortion": [0.0] * 5,
    }
    (root / "calibration").mkdir(exist_ok=True)
    (root / "calibration" / "camera.yaml").write_text(yaml.safe_dump(cal))
    rows = []
    planned = {t.take_id for t in plan_takes(load_protocol("demo"), "D2")}
    for take_id in videos:
        assert take_id in planned, take_id
        vid, photo = videos[take_id], photos.get(take_id)
        vrel, prel = f"videos/{take_id}.mp4", f"apriltag/{take_id}.png"
        if vid is not None:
            (root / "videos").mkdir(exist_ok=True)
            (root / vrel).write_bytes(Path(vid).read_bytes())
        if photo is not None:
            (root / "apriltag").mkdir(exist_ok=True)
            (root / prel).write_bytes(Path(photo).read_bytes())
        rows.append((take_id, vrel, prel))
    write_takes_table(root, rows)
    return root


DEMO_TAKES = [t.take_id for t in plan_takes(load_protocol("demo"), "D2")]
