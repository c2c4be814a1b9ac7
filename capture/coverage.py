"""Coverage of a session against its capture plan: missing, extra and duplicate takes, each named."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from capture.session import read_session_info, scan_takes
from protocols import Protocol, load_protocol, plan_takes


@dataclass(frozen=True)
class CoverageReport:
    session: str
    planned: int
    present: int
    missing: list[str] = field(default_factory=list)
    missing_files: list[str] = field(default_factory=list)
    extra: list[str] = field(default_factory=list)
    duplicate: list[str] = field(default_factory=list)
    bad_paths: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return not (self.missing or self.missing_files or self.extra or self.duplicate or self.bad_paths)

    def lines(self) -> list[str]:
        out = [f"{self.session}: {self.present}/{self.planned} planned takes present"]
        for label, items in (
            ("missing take", self.missing),
            ("missing file", self.missing_files),
            ("extra take", self.extra),
            ("duplicate", self.duplicate),
            ("bad path", self.bad_paths),
        ):
            out += [f"  {label}: {item}" for item in items]
        out.append("  complete" if self.complete else "  INCOMPLETE")
        return out


def check_coverage(session_dir: Path | str, protocol: Protocol | None = None) -> CoverageReport:
    """Compare ``takes.csv`` and the media on disk with the plan for the session's subject and field."""
    root = Path(session_dir)
    info = read_session_info(root)
    proto = protocol or load_protocol(info.protocol_name)
    takes, problems = scan_takes(root, proto, info.field)
    planned = [t.take_id for t in plan_takes(proto, info.field)]
    present = {t.take_id for t in takes}
    missing_files = [
        f"{t.take_id}: {p.relative_to(root)}"
        for t in takes
        for p in (t.video, t.apriltag_photo)
        if not p.is_file()
    ]
    return CoverageReport(
        session=str(root),
        planned=len(planned),
        present=len(present),
        missing=[tid for tid in planned if tid not in present],
        missing_files=missing_files,
        extra=[p.message for p in problems if p.kind == "unknown"],
        duplicate=[p.message for p in problems if p.kind == "duplicate"],
        bad_paths=[p.message for p in problems if p.kind == "path"],
    )
