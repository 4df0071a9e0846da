"""Runs recompile_probe.py in a fresh interpreter and checks its frames (for the tests)."""
import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).with_name("recompile_probe.py")


def probe(cfg: dict) -> list[dict]:
    """The probe's frames; asserts each launched kernels and frames 2, 3 compiled none."""
    run = subprocess.run([sys.executable, str(SCRIPT), json.dumps(cfg)], capture_output=True,
                         text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    frames = json.loads(run.stdout.strip().splitlines()[-1])
    for k, f in enumerate(frames):
        assert f["kernels"] > 0, f"frame {k} launched no kernel: the probe measured nothing"
        if k >= 2:
            assert not f["compiled"], f"frame {k} compiled {len(f['compiled'])} new kernels: {f}"
    return frames
