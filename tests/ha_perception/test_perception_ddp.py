"""Data-parallel dSLATE training: torchrun, 2 CPU processes over gloo, a few steps."""
import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent('''
    import sys
    from pathlib import Path
    import torch
    import dataclasses
    from ha_perception.config import named_config
    from ha_perception.training.train import train
    from ha_perception.training.trainer import Trainer

    data, out = sys.argv[1], Path(sys.argv[2])
    cpu = named_config("cpu", "block-rearrange")[0]  # spatial slots on a tiny size
    tiny = dataclasses.replace(
        cpu, image_size=16, conv_hidden=8, token_dim=16,
        slots=dataclasses.replace(cpu.slots, num_slots=3, slot_dim=12, z_dim=8, mlp_hidden=16),
        decoder=dataclasses.replace(cpu.decoder, hidden=8, layers=1),
        dynamics=dataclasses.replace(cpu.dynamics, layers=1, heads=2, hidden=16))
    run = Trainer.run

    def run_and_report(self):
        run(self)  # then record this rank's weights: DDP must have kept them identical
        total = sum(float(p.double().sum()) for p in self.model.parameters())
        (out / f"rank{self.rank}.txt").write_text(repr(total))

    Trainer.run = run_and_report
    train(data, out, "cpu", "block-rearrange", {"steps": 3, "batch_size": 2, "eval_interval": 3,
          "eval_episodes": 2, "warmup_steps": 1}, val=data, gen=data, progress=False,
          model_config=tiny)
''')


@pytest.mark.timeout(120)
def test_ddp_gloo_two_processes(tmp_path):
    from ha_sim_bridge.dataset import generate

    data = tmp_path / "block-rearrange-2"
    generate("block-rearrange", data, episodes=4, num_objects=2, episode_length=3, image_size=32,
             progress=False)
    script = tmp_path / "ddp_train.py"
    script.write_text(SCRIPT)
    out = tmp_path / "run"
    out.mkdir()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           str(script), str(data), str(out)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=110)
    assert proc.returncode == 0, proc.stderr[-3000:]
    import torch

    assert torch.load(out / "checkpoint.pt", weights_only=True)["step"] == 3
    assert (out / "rank0.txt").read_text() == (out / "rank1.txt").read_text()
    import json

    assert json.loads((out / "config.json").read_text())["data"]["world_size"] == 2
