"""The session folder: the contract between a real capture and the toolkit.

::

    SESSION_DIR/
      session.yaml          subject pseudonym, height, field, protocol, phone, calibration, consent
      takes.csv             take_id,video,apriltag_photo[,note]: one line per take, paths relative to SESSION_DIR
      videos/               the selfie videos (any container PyAV reads: .mp4, .mov)
      apriltag/             the rear-camera photos of the AprilTag on the screen
      calibration/          ChArUco photos of the rear camera, and/or camera.yaml (its intrinsics)

Everything here is validated on load; errors name the file and line. A session without recorded consent
is refused.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

import yaml

from protocols import PlannedTake, Protocol, load_protocol, plan_takes

SESSION_FILE = "session.yaml"
TAKES_FILE = "takes.csv"
TAKES_COLUMNS = ("take_id", "video", "apriltag_photo")
# A pseudonym is a short code (letters then digits, e.g. S01, P-0042), never a name.
PSEUDONYM = re.compile(r"^[A-Za-z]{1,4}[-_]?[0-9]{1,6}$")


class SessionError(ValueError):
    """A session folder breaks the contract; the message names file (and line) and the problem."""


class ConsentError(SessionError):
    """The session has no recorded consent and must not be processed."""


@dataclass(frozen=True)
class Consent:
    recorded: bool
    form_id: str
    date: str


@dataclass(frozen=True)
class SessionInfo:
    """The parsed ``session.yaml``."""

    session_id: str
    subject: str
    height_m: float
    field: str
    protocol_name: str
    protocol_version: int
    phone_model: str
    calibration: str  # path, relative to the session folder, of camera.yaml or of the ChArUco photo folder
    consent: Consent
    captured_on: str = ""
    # the phone saved its selfie videos as a mirror image (iPhone: Settings > Camera > Mirror Front Camera;
    # "save selfies as previewed" on some Android phones), which no display matrix records
    selfies_mirrored: bool = False


@dataclass(frozen=True)
class SessionTake:
    """One line of ``takes.csv`` joined with its planned take."""

    planned: PlannedTake
    video: Path
    apriltag_photo: Path
    line: int

    @property
    def take_id(self) -> str:
        return self.planned.take_id


@dataclass(frozen=True)
class TakesProblem:
    """A problem found in ``takes.csv``; ``kind`` is one of unknown, duplicate, path, format."""

    kind: str
    take_id: str
    line: int
    message: str


@dataclass(frozen=True)
class Session:
    root: Path
    info: SessionInfo
    protocol: Protocol
    takes: tuple[SessionTake, ...]

    @property
    def session_file(self) -> Path:
        return self.root / SESSION_FILE


def _fail(path: Path, problem: str, line: int | None = None) -> SessionError:
    where = f"{path}:{line}" if line else str(path)
    return SessionError(f"{where}: {problem}")


def read_session_info(root: Path) -> SessionInfo:
    """Parse and validate ``session.yaml``; refuses a session without recorded consent."""
    path = Path(root) / SESSION_FILE
    if not path.is_file():
        raise _fail(path, "missing: every session folder needs a session.yaml")
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise _fail(path, f"not valid YAML: {exc}") from exc
    if not isinstance(raw, dict):
        raise _fail(path, f"expected a mapping at the top level, found {type(raw).__name__}")

    def need(key: str, kind: type | tuple[type, ...], obj: dict[str, Any] = raw, prefix: str = "") -> Any:
        if key not in obj:
            raise _fail(path, f"field '{prefix}{key}' is missing")
        val = obj[key]
        if isinstance(val, bool) and kind is not bool or not isinstance(val, kind):
            raise _fail(
                path, f"field '{prefix}{key}': expected {getattr(kind, '__name__', kind)}, found {val!r}"
            )
        return val

    consent_raw = raw.get("consent")
    if not isinstance(consent_raw, dict) or consent_raw.get("recorded") is not True:
        raise ConsentError(
            f"{path}: consent is not recorded (need 'consent: {{recorded: true, form_id: ..., date: ...}}'); "
            "the session is refused and nothing of it is processed"
        )
    form_id = need("form_id", str, consent_raw, "consent.")
    if not form_id.strip():
        raise ConsentError(f"{path}: consent.form_id is empty; the session is refused")
    consent = Consent(True, form_id, str(need("date", (str, object), consent_raw, "consent.")))

    subject = need("subject", str)
    if not PSEUDONYM.match(subject):
        raise _fail(
            path,
            f"field 'subject': {subject!r} is not a pseudonym code like 'S01' or 'P-0042' "
            "(letters then digits); never store a name",
        )
    height = need("height_m", (int, float))
    if not 0.5 < float(height) < 2.6:
        raise _fail(path, f"field 'height_m': {height!r} is not a plausible height in metres")
    proto = need("protocol", dict)
    phone = raw.get("phone", {}) or {}
    if not isinstance(phone, dict):
        raise _fail(path, f"field 'phone': expected a mapping, found {phone!r}")
    mirrored = phone.get("selfies_mirrored", False)
    if not isinstance(mirrored, bool):
        raise _fail(path, f"field 'phone.selfies_mirrored': expected true or false, found {mirrored!r}")
    calibration = need("calibration", str)
    _check_relative(path, calibration, "calibration")
    return SessionInfo(
        session_id=need("session_id", str),
        subject=subject,
        height_m=float(height),
        field=need("field", str),
        protocol_name=need("name", str, proto, "protocol."),
        protocol_version=int(need("version", int, proto, "protocol.")),
        phone_model=str(phone.get("model", "unknown")),
        calibration=calibration,
        consent=consent,
        captured_on=str(raw.get("captured_on", "")),
        selfies_mirrored=mirrored,
    )


def _check_relative(path: Path, value: str, what: str, line: int | None = None) -> PurePosixPath:
    p = PurePosixPath(value.replace("\\", "/"))
    if not value.strip():
        raise _fail(path, f"{what} is empty", line)
    if p.is_absolute() or re.match(r"^[A-Za-z]:", value):
        raise _fail(
            path, f"{what} {value!r} is an absolute path; paths must be relative to the session folder", line
        )
    if ".." in p.parts:
        raise _fail(path, f"{what} {value!r} leaves the session folder ('..' is not allowed)", line)
    return p


def scan_takes(root: Path, protocol: Protocol, field: str) -> tuple[list[SessionTake], list[TakesProblem]]:
    """Read ``takes.csv`` leniently: every valid take, and every problem found (for coverage checks)."""
    path = Path(root) / TAKES_FILE
    if not path.is_file():
        raise _fail(path, "missing: every session folder needs a takes.csv")
    planned = {t.take_id: t for t in plan_takes(protocol, field)}
    takes: list[SessionTake] = []
    problems: list[TakesProblem] = []
    seen: dict[str, int] = {}
    seen_files: dict[str, int] = {}
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        missing_cols = [c for c in TAKES_COLUMNS if c not in (reader.fieldnames or [])]
        if missing_cols:
            raise _fail(path, f"header lacks columns {missing_cols}; expected {list(TAKES_COLUMNS)}", 1)
        for row in reader:
            line = reader.line_num
            tid = (row.get("take_id") or "").strip()
            if tid not in planned:
                problems.append(
                    TakesProblem(
                        "unknown",
                        tid,
                        line,
                        f"{path}:{line}: take id {tid!r} is not in the "
                        f"plan of protocol {protocol.ref} for field {field}",
                    )
                )
                continue
            if tid in seen:
                problems.append(
                    TakesProblem(
                        "duplicate",
                        tid,
                        line,
                        f"{path}:{line}: take {tid} is listed again (first on line {seen[tid]})",
                    )
                )
                continue
            try:
                video = _check_relative(path, (row.get("video") or "").strip(), "video", line)
                photo = _check_relative(
                    path, (row.get("apriltag_photo") or "").strip(), "apriltag_photo", line
                )
            except SessionError as exc:
                problems.append(TakesProblem("path", tid, line, str(exc)))
                continue
            dup_file = next((str(f) for f in (video, photo) if str(f) in seen_files), None)
            if dup_file:
                problems.append(
                    TakesProblem(
                        "duplicate",
                        tid,
                        line,
                        f"{path}:{line}: file {dup_file} is already used on line {seen_files[dup_file]}",
                    )
                )
                continue
            seen[tid] = line
            seen_files[str(video)] = line
            seen_files[str(photo)] = line
            takes.append(SessionTake(planned[tid], Path(root) / video, Path(root) / photo, line))
    return takes, problems


def load_session(root: Path | str, protocol: Protocol | None = None) -> Session:
    """Load a session strictly: consent, session.yaml, protocol match and a clean takes.csv, or SessionError."""
    root = Path(root)
    if not root.is_dir():
        raise SessionError(f"{root}: not a session folder (no such directory)")
    info = read_session_info(root)
    proto = protocol or load_protocol(info.protocol_name)
    if (proto.name, proto.version) != (info.protocol_name, info.protocol_version):
        raise _fail(
            root / SESSION_FILE,
            f"protocol {info.protocol_name}@v{info.protocol_version} does not match "
            f"the loaded protocol {proto.ref}",
        )
    if info.field not in proto.fields:
        raise _fail(
            root / SESSION_FILE,
            f"field {info.field!r} is not in protocol {proto.ref} ({sorted(proto.fields)})",
        )
    takes, problems = scan_takes(root, proto, info.field)
    if problems:
        raise SessionError("; ".join(p.message for p in problems))
    return Session(root=root, info=info, protocol=proto, takes=tuple(takes))


def write_session_info(root: Path, info: SessionInfo) -> None:
    """Write ``session.yaml`` (used by the simulator, and by operators' tooling)."""
    from protocols import write_text_atomic

    doc = {
        "session_id": info.session_id,
        "subject": info.subject,
        "height_m": round(info.height_m, 4),
        "field": info.field,
        "protocol": {"name": info.protocol_name, "version": info.protocol_version},
        "phone": {"model": info.phone_model} | ({"selfies_mirrored": True} if info.selfies_mirrored else {}),
        "calibration": info.calibration,
        "consent": {
            "recorded": info.consent.recorded,
            "form_id": info.consent.form_id,
            "date": info.consent.date,
        },
        "captured_on": info.captured_on,
    }
    write_text_atomic(Path(root) / SESSION_FILE, yaml.safe_dump(doc, sort_keys=False))


def write_takes_table(root: Path, rows: list[tuple[str, str, str]]) -> None:
    """Write ``takes.csv`` from (take_id, video, apriltag_photo) rows with session-relative paths."""
    import io

    from protocols import write_text_atomic

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(TAKES_COLUMNS)
    w.writerows(rows)
    write_text_atomic(Path(root) / TAKES_FILE, buf.getvalue())
