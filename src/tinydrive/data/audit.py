"""Audit datasets: counts, duplicate rows, train/test leakage, every bad file.

Duplicates are byte-identical decoded rows (143 uint8 values). Within a
split, ``rows`` counts the rows that repeat an earlier one (N minus the
number of distinct rows). Across two splits ``a`` and ``b``, ``rows``
counts the rows of ``b`` whose exact line also occurs in ``a`` (for
``a = training``, ``b = test``: test rows a model may have seen), and
``unique_rows`` the distinct lines shared.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tinydrive.data.dataset import name_metadata, row_hashes
from tinydrive.data.reader import LoadConfig, ScanResult, scan, state_problems
from tinydrive.errors import DatasetError, Problem
from tinydrive.states import STATES


def _overlap(hashes_a: np.ndarray, hashes_b: np.ndarray) -> tuple[int, int]:
    """Return (rows of b found in a, distinct rows shared)."""
    in_a = np.isin(hashes_b, hashes_a)
    return int(in_a.sum()), int(len(np.unique(hashes_b[in_a])))


def _duplicates(hashes: np.ndarray) -> tuple[int, int]:
    """Return (rows repeating an earlier row, distinct rows that repeat)."""
    _, counts = np.unique(hashes, return_counts=True)
    return int(len(hashes) - len(counts)), int((counts > 1).sum())


def _split_order(split: str) -> int:
    return {"training": 0, "validation": 1, "test": 2}.get(split, 3)


@dataclass
class DatasetAudit:
    """The audit of one dataset path."""

    path: str
    name: str = ""
    kind: str = ""
    sha256: str = ""
    splits: dict[str, dict[str, Any]] = field(default_factory=dict)
    duplicates_within: list[dict[str, Any]] = field(default_factory=list)
    duplicates_across: list[dict[str, Any]] = field(default_factory=list)
    bad_files: list[Problem] = field(default_factory=list)
    hashes: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def to_json(self) -> dict[str, Any]:
        """Return the JSON-ready form (the stable shape of ``data audit --json``)."""
        return {
            "path": self.path,
            "name": self.name,
            "kind": self.kind,
            "sha256": self.sha256,
            "metadata": name_metadata(self.name),
            "splits": self.splits,
            "duplicates_within": self.duplicates_within,
            "duplicates_across": self.duplicates_across,
            "bad_files": [p.to_json() for p in self.bad_files],
        }


@dataclass
class AuditReport:
    """The audit of several paths, and the overlaps between them."""

    datasets: list[DatasetAudit]
    across_datasets: list[dict[str, Any]]

    @property
    def bad_files(self) -> list[Problem]:
        """Every bad file or folder of every dataset (and every state a split lacks)."""
        return [p for d in self.datasets for p in d.bad_files]

    @property
    def ok(self) -> bool:
        """True when no dataset has a bad file or layout fault."""
        return not self.bad_files

    def to_json(self) -> dict[str, Any]:
        """Return the JSON-ready form of the whole report."""
        return {
            "datasets": [d.to_json() for d in self.datasets],
            "across_datasets": self.across_datasets,
            "bad_files": [p.to_json() for p in self.bad_files],
            "ok": self.ok,
        }

    def render(self) -> str:
        """Return the report as human-readable text."""
        out: list[str] = []
        for d in self.datasets:
            out.append(f"{d.path}" + (f"  ({d.name}, {d.kind}, sha256 {d.sha256[:12]})" if d.name else ""))
            if d.splits:
                header = f"  {'state':<16}" + "".join(f"{s:>10}" for s in d.splits)
                out.append(header)
                for state in STATES:
                    out.append(f"  {state:<16}" + "".join(f"{v['states'].get(state, 0):>10}" for v in d.splits.values()))
                out.append(f"  {'total':<16}" + "".join(f"{v['total']:>10}" for v in d.splits.values()))
            for dup in d.duplicates_within:
                out.append(f"  duplicates within {dup['split']}: {dup['rows']} rows repeat an earlier row "
                           f"({dup['groups']} distinct lines repeat)")
            for dup in d.duplicates_across:
                out.append(f"  {dup['b']} rows also in {dup['a']}: {dup['rows']} of {d.splits[dup['b']]['total']} "
                           f"({dup['unique_rows']} distinct lines)")
            if d.bad_files:
                out.append(f"  bad files and folders: {len(d.bad_files)}")
                out.extend(f"    {p}" for p in d.bad_files)
            out.append("")
        if self.across_datasets:
            out.append("overlaps between datasets (rows of b also in a):")
            for o in self.across_datasets:
                out.append(f"  {o['b']} in {o['a']}: {o['rows']} rows ({o['unique_rows']} distinct lines)")
            out.append("")
        out.append(f"{len(self.bad_files)} bad file(s) or folder(s)" if self.bad_files else "no bad files")
        return "\n".join(out)


def _audit_scan(result: ScanResult) -> DatasetAudit:
    audit = DatasetAudit(path=result.path, name=result.name, kind=result.kind, sha256=result.sha256)
    audit.bad_files = list(result.problems) + list(result.tree_problems) + state_problems(result)
    splits = sorted(result.rows, key=_split_order)
    for split in splits:
        rows = result.rows[split]
        audit.splits[split] = {
            "folder": result.split_folders.get(split, split),
            "total": len(rows),
            "states": {s: rows.counts().get(s, 0) for s in STATES},
        }
        audit.hashes[split] = row_hashes(rows.lines)
        dup_rows, groups = _duplicates(audit.hashes[split])
        audit.duplicates_within.append({"split": split, "rows": dup_rows, "groups": groups})
    for i, a in enumerate(splits):
        for b in splits[i + 1:]:
            rows, unique = _overlap(audit.hashes[a], audit.hashes[b])
            audit.duplicates_across.append({"a": a, "b": b, "rows": rows, "unique_rows": unique})
    return audit


def audit(paths: list[str | Path], config: LoadConfig | None = None) -> AuditReport:
    """Audit every path; a path that cannot be read at all is reported, not raised.

    Returns:
        an :class:`AuditReport`; ``report.ok`` is False when any file is bad.
    """
    config = config or LoadConfig()
    audits: list[DatasetAudit] = []
    for path in paths:
        try:
            audits.append(_audit_scan(scan(path, config)))
        except DatasetError as exc:
            audits.append(DatasetAudit(path=str(path), bad_files=exc.problems or [Problem(str(path), exc.message)]))
    across: list[dict[str, Any]] = []
    named = [(k, f"{d.name}/{s}", d.hashes[s], s) for k, d in enumerate(audits) for s in d.hashes]
    for i, first in enumerate(named):
        for second in named[i + 1:]:
            if first[0] == second[0]:
                continue  # within one dataset: already in its duplicates_across
            # Put a test split second, so "rows" counts the test rows that leak.
            a, b = (second, first) if _split_order(first[3]) > _split_order(second[3]) else (first, second)
            rows, unique = _overlap(a[2], b[2])
            if rows:
                across.append({"a": a[1], "b": b[1], "rows": rows, "unique_rows": unique})
    return AuditReport(datasets=audits, across_datasets=across)
