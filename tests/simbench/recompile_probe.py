"""Run as a script (``python recompile_probe.py '{json}'``) by the recompilation tests:
renders four frames of the default gear, each with a new pose, focal plane and seed, in
a fresh interpreter, and prints per frame the JIT kernels launched and those compiled.

A fresh interpreter, because Dr.Jit's kernel cache and its pending variables are
process-wide: in the test process, what earlier tests left behind can show up in (or
be missing from) the frames' kernel history and make the count depend on test order.
"""
import json
import sys

import numpy as np


def main(cfg: dict) -> list[dict]:
    from simbench.backend import mitsuba
    mitsuba()
    import drjit as dr
    from scenes.camera import Camera, Microscope, Optics
    from scenes.gear import build_gear
    from scenes.geometry import euler_zyx_to_matrix
    from simbench.scene import SceneHandle
    o = Optics()
    w, h, um = cfg["film"]
    m = Microscope(optics=o, camera=Camera(width=w, height=h, principal_point=((w - 1) / 2, (h - 1) / 2),
                                           pixel_pitch_um=um * o.magnification))
    kw = {k: cfg[k] for k in ("integrator", "integrator_options") if k in cfg}
    handle = SceneHandle.build(build_gear(), m, substrate=True, spp=cfg["spp"], **kw)
    out = []
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()
    for k in range(4):
        handle.set_frame(euler_zyx_to_matrix(3.0 * k, 1.0 * k, -0.5 * k),
                         np.array([cfg.get("x0", 0.0) + 0.5 * k, -0.2 * k, 0.7 * k]),
                         focal_z=-1.0 + 0.9 * k)
        handle.render(seed=k)
        jit = [e for e in dr.kernel_history() if e.get("type") == dr.KernelType.JIT]
        quiet = getattr(handle.scene.integrator(), "last_quiet_fraction", None)
        out.append({"quiet": quiet, "kernels": len(jit),
                    "compiled": [str(e["hash"]) for e in jit if not e.get("cache_hit")]})
    return out


if __name__ == "__main__":
    print(json.dumps(main(json.loads(sys.argv[1]))))
