"""The run's metrics CSV and human-readable log (rank 0 only), consistent across resumes."""
from __future__ import annotations

import csv
import io
import math
from pathlib import Path

from ha_msgs_py.files import append_text, atomic_write

__all__ = ["COLUMNS", "RunLog"]

COLUMNS = (
    "step", "minutes", "images", "lr", "tau",
    "loss_total", "loss_recon", "loss_consistency", "loss_pred", "loss_dvae_mse", "loss_identity",
    "loss_track", "fg_ari", "fg_ari_tok", "isolate", "isolate_s", "align",
    "gen_fg_ari", "gen_fg_ari_tok", "gen_isolate", "gen_isolate_s", "gen_align", "eval_seconds",
)


class RunLog:
    """Appends one row per evaluation to ``metrics.csv`` and one line to ``train.log``.

    Opened at ``resume_step``, it first drops the rows and lines logged after that step: they
    describe weights that the interrupted run never checkpointed. A run that starts at step 0
    (none checkpointed yet) drops them all, the step-0 evaluation included, which it logs again.
    """

    def __init__(self, run_dir: Path, resume_step: int) -> None:
        self.csv_path = Path(run_dir) / "metrics.csv"
        self.log_path = Path(run_dir) / "train.log"

        def kept(step: str) -> bool:
            return step.isdigit() and int(step) <= resume_step and resume_step > 0

        rows = []
        if self.csv_path.exists():
            with self.csv_path.open(newline="") as f:
                rows = [r for r in csv.DictReader(f) if kept(r.get("step") or "")]
        atomic_write(self.csv_path, lambda tmp: _write_csv(tmp, rows))
        if self.log_path.exists():
            lines = [ln for ln in self.log_path.read_text().splitlines(keepends=True)
                     if not ln.startswith("step=") or kept(ln.split()[0].removeprefix("step="))]
            atomic_write(self.log_path, lambda tmp: tmp.write_text("".join(lines)))

    def append(self, row: dict) -> None:
        clean = {k: _fmt(row.get(k)) for k in COLUMNS}
        line = io.StringIO()
        csv.DictWriter(line, COLUMNS, extrasaction="ignore").writerow(clean)
        append_text(self.csv_path, line.getvalue())
        self.message(" ".join(f"{k}={v}" for k, v in clean.items() if v != ""))

    def message(self, text: str) -> None:
        append_text(self.log_path, text + "\n")


def _fmt(value) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def _write_csv(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, COLUMNS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
