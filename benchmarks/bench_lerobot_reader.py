"""An independent reader opens an HA export: LeRobot's own ``LeRobotDataset`` (run by hand).

    .venv/bin/python benchmarks/bench_lerobot_reader.py [--venv /tmp/lerobot-venv]
        [--lerobot 0.4.4] [--episodes 20]

Builds a scratch venv outside the repository with ``lerobot`` (0.4.4: the newest release whose
``Requires-Python`` admits 3.11; later ones need 3.12) as pip resolves it (torch < 2.11 and
its CUDA libraries from PyPI: about 8 GiB) and, only where that fails, with ``--no-deps`` over
this machine's CPU torch and the packages its dataset code imports (each attempt and pip's
last lines are recorded). It then exports ``--episodes`` generated block-rearrange
episodes with ``ha data export --format lerobot`` and, in that venv, opens the folder with
``lerobot.datasets.lerobot_dataset.LeRobotDataset`` (and with ``datasets.load_dataset
("parquet")``), checks the episode and frame counts, the features and one decoded image
and its action against HA's. Writes benchmarks/results/lerobot-reader.json and .md.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import textwrap
from pathlib import Path

import numpy as np

from ha_msgs_py.files import atomic_write_text, write_json
from ha_msgs_py.provenance import provenance

RESULTS = Path(__file__).resolve().parent / "results"
#: what lerobot's dataset code imports, beyond torch (installed with --no-deps)
DATASET_DEPS = ["datasets>=4.0.0,<5.0.0", "huggingface-hub>=0.34.2,<0.36.0", "accelerate",
                "fsspec", "pandas", "pyarrow", "pillow", "packaging>=24.2,<26.0", "numpy",
                "jsonlines", "av>=15.0.0,<16.0.0", "einops", "draccus==0.10.0", "termcolor",
                "deepdiff", "torchvision"]

CHECK = textwrap.dedent("""
    import json, sys
    import numpy as np
    folder, expected = sys.argv[1], json.loads(sys.argv[2])
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    ds = LeRobotDataset("local/ha-export", root=folder)
    k = expected["frame"]
    item = ds[k]
    image = item["observation.image"]
    pixels = (image.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    want = np.load(expected["pixels"])
    from datasets import load_dataset
    plain = load_dataset("parquet", data_files=folder + "/data/*/*.parquet", split="train")
    print(json.dumps({
        "lerobot_num_episodes": ds.num_episodes, "lerobot_num_frames": ds.num_frames,
        "lerobot_len": len(ds), "lerobot_fps": ds.fps,
        "lerobot_features": sorted(ds.features), "image_shape": list(image.shape),
        "image_equal": bool(np.array_equal(pixels, want)),
        "action": [float(v) for v in item["action"]],
        "action_equal": [float(v) for v in item["action"]] == expected["action"],
        "task": item["task"], "episode_index": int(item["episode_index"]),
        "datasets_rows": plain.num_rows, "datasets_columns": sorted(plain.column_names)}))
""")


def _pip(venv: Path, *args: str) -> tuple[bool, str]:
    done = subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q",
                           "--disable-pip-version-check", *args], capture_output=True, text=True)
    lines = [ln for ln in done.stderr.splitlines() if ln.strip() and "is ignored" not in ln]
    return done.returncode == 0, "\n".join(lines[-12:])


def _venv(venv: Path, version: str) -> list[dict]:
    """Build the scratch venv (module doc); the install attempts, each with pip's last lines."""
    attempts = []
    if not (venv / "bin" / "python").exists():
        subprocess.run(["python3", "-m", "venv", str(venv)], check=True)
    ok, said = _pip(venv, f"lerobot=={version}")  # as pip resolves it: torch < 2.11 from PyPI
    attempts.append({"pip": f"install lerobot=={version}", "ok": ok, "said": said})
    if not ok:
        ok, said = _pip(venv, "torch==2.13.0", "torchvision", *DATASET_DEPS)
        attempts.append({"pip": "install torch==2.13.0 (CPU, local) " + " ".join(DATASET_DEPS),
                         "ok": ok, "said": said})
        ok, said = _pip(venv, "--no-deps", f"lerobot=={version}")
        attempts.append({"pip": f"install --no-deps lerobot=={version}", "ok": ok, "said": said})
    return attempts


def main() -> None:
    from ha_lab.lerobot_export import export_lerobot
    from ha_sim_bridge.dataset import generate

    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--venv", default="/tmp/lerobot-venv")
    p.add_argument("--lerobot", default="0.4.4")
    p.add_argument("--episodes", type=int, default=20)
    args = p.parse_args()
    attempts = _venv(Path(args.venv), args.lerobot)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ds = generate("block-rearrange", tmp / "ds", episodes=args.episodes, shard_size=8,
                      progress=False)
        export_lerobot(ds.root, tmp / "lr")
        frame = args.episodes * 5 - 3  # a frame of the last data file
        one = ds.load(("images", "actions"), frame // 5, frame // 5 + 1)
        np.save(tmp / "pixels.npy", one["images"][0, frame % 5])
        expected = {"frame": frame, "pixels": str(tmp / "pixels.npy"),
                    "action": [float(v) for v in one["actions"][0, frame % 5]]}
        done = subprocess.run([str(Path(args.venv) / "bin" / "python"), "-c", CHECK,
                               str(tmp / "lr"), json.dumps(expected)], capture_output=True,
                              text=True)
        info = json.loads((tmp / "lr" / "meta" / "info.json").read_text())
    version = subprocess.run([str(Path(args.venv) / "bin" / "python"), "-m", "pip", "show",
                              "lerobot"], capture_output=True, text=True).stdout
    read = json.loads(done.stdout.strip().splitlines()[-1]) if done.returncode == 0 else None
    row = {"lerobot": next((ln.split(": ", 1)[1] for ln in version.splitlines()
                            if ln.startswith("Version")), None),
           "venv": "a scratch venv outside the repository (--venv)",
           "install_attempts": attempts, "episodes": args.episodes,
           "frames": args.episodes * 5, "features": sorted(info["features"]),
           "read": read, "reader_error": None if read else done.stderr.strip()[-3000:],
           **provenance()}
    if read:
        row["checks"] = {"frames": read["lerobot_num_frames"] == args.episodes * 5
                         and read["datasets_rows"] == args.episodes * 5,
                         "episodes": read["lerobot_num_episodes"] == args.episodes,
                         "features": set(info["features"]) <= set(read["lerobot_features"]),
                         "image": read["image_equal"], "action": read["action_equal"]}
    write_json(RESULTS / "lerobot-reader.json", row)
    lines = ["# An HA export read by LeRobot", "",
             f"lerobot {row['lerobot']} in a scratch venv outside the repository; "
             f"{args.episodes} block-rearrange "
             f"episodes exported with `ha data export --format lerobot`.", "",
             "| install | ok | pip said (last lines) |", "|---|---|---|"]
    for a in attempts:
        said = a["said"][-300:].replace("\n", " / ") or "-"
        lines.append(f"| `pip {a['pip']}` | {a['ok']} | {said} |")
    lines += ["", "| check | result |", "|---|---|"]
    lines += ([f"| {k} | {v} |" for k, v in row["checks"].items()] if read else
              [f"| read | failed: {row['reader_error'][-300:]} |"])
    atomic_write_text(RESULTS / "lerobot-reader.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
