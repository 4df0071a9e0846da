"""The rendering engine: scenario -> frames with exact ground truth.

One scene load per worker process; per frame only the body's pose and the
focal plane change (:class:`simbench.scene.SceneHandle`), so the compiled
kernels are reused. Frames render in parallel across processes (``spawn``:
Dr.Jit is not fork-safe), the parent writes them through
:class:`simbench.dataset.DatasetWriter` (atomic, resumable, checksummed) and
shows a progress bar with frames per second and time remaining.

Per-frame seeds derive from the scenario seed and the frame index alone, so
the same scenario and seed give the same frames, bit for bit, whatever the
number of workers or the order frames are rendered in.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import platform
import time
from pathlib import Path

import numpy as np

from scenes.camera import project
from scenes.scenario import Scenario, scenario_from_dict

__all__ = ["frame_seed", "frame_truth", "FrameRenderer", "render_dataset", "estimate_mc_noise",
           "noise_pair_streams", "default_noise_pairs", "software_versions", "dataset_manifest"]

STREAM_RENDER, STREAM_CAMERA, STREAM_NOISE_CHECK = 0, 1, 2
#: streams from here on belong to the noise check's further seed pairs (noise_pair_streams)
STREAM_NOISE_PAIRS = 1 << 16
#: seed pairs of :func:`estimate_mc_noise` by default, and the most a dataset's check uses
#: by default (:func:`default_noise_pairs`)
NOISE_PAIRS = 4
NOISE_PAIRS_LIMIT = 256


def frame_seed(seed: int, index: int, stream: int = STREAM_RENDER) -> int:
    """Deterministic 31-bit seed for (scenario seed, frame, stream)."""
    return int(np.random.SeedSequence([int(seed), int(index), int(stream)]).generate_state(1)[0]
               & 0x7FFFFFFF)


def _visitor_mesh(model):
    """The visitor of ``[faults.sample]``: the printed part's mesh, its base centre (x = y = 0,
    z = ``base_z``) at the origin."""
    base = model.base_z if model.base_z is not None else float(model.mesh.bounds[0, 2])
    mesh = model.mesh.copy()
    mesh.apply_translation([0.0, 0.0, -float(base)])
    return mesh


def frame_truth(scenario: Scenario, poses, i: int):
    """Exact ground truth of frame ``i`` (a :class:`simbench.dataset.FrameTruth`)."""
    from .dataset import FrameTruth
    m, micro = scenario.model, scenario.microscope
    X = m.feature_points @ poses.R[i].T + poses.t[i]
    uv = project(m.feature_points, poses.R[i], poses.t[i], micro)
    W, H = micro.camera.width, micro.camera.height
    visible = (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
    log = None if poses.stage_log_z is None else float(poses.stage_log_z[i])
    return FrameTruth(index=i, time_s=float(poses.time_s[i]), stage_z=float(poses.stage_z[i]),
                      focal_z=float(poses.focal_z[i]), R=poses.R[i], t=poses.t[i],
                      feature_uv=uv, feature_depth=X[:, 2] - poses.focal_z[i],
                      feature_visible=visible, stage_log_z=log)


class FrameRenderer:
    """Renders frames of one scenario in this process (one scene load)."""

    def __init__(self, scenario: Scenario, threads: int | None = None):
        from .backend import init
        init()
        import drjit as dr
        if threads:
            dr.set_thread_count(int(threads))
        from .exposure import Exposure
        from .imaging import airy_psf, background_radiance
        from .scene import SceneHandle
        self.scenario = scenario
        self.poses = scenario.poses()
        self.exposure = Exposure(scenario, self.poses.time_s)
        rs = scenario.render
        opt = scenario.microscope.optics
        cond = scenario.faults.condenser
        self.handle = SceneHandle.build(scenario.model, scenario.microscope,
                                        substrate=scenario.sample.substrate, spp=rs.spp,
                                        max_depth=rs.max_depth, integrator=rs.integrator,
                                        integrator_options=rs.integrator_options, condenser=cond,
                                        debris=(scenario.debris_centres(self.poses), scenario.faults.sample)
                                        if scenario.faults.sample.debris_count else None,
                                        visitor=_visitor_mesh(scenario.model)
                                        if scenario.faults.sample.visitor_speed_um_per_s else None)
        self.visitor = scenario.visitor_path(self.poses)
        # the exposure is set on the true background (the true condenser's)
        self.background = background_radiance(opt, scenario.sample.substrate) if not cond.active else \
            background_radiance(cond.true_optics(opt), scenario.sample.substrate,
                                cone_tilt_deg=cond.tilt_deg)
        self.psf = airy_psf(opt.na_objective, opt.wavelength_um, scenario.microscope.um_per_px) \
            if rs.psf else None

    def radiance(self, i: int, stream: int = STREAM_RENDER) -> np.ndarray:
        """Raw radiance of frame ``i`` (before the PSF), (H, W) float32."""
        p = self.poses
        self.handle.set_frame(p.R[i], p.t[i], p.focal_z[i], interface_z=p.interface_z[i],
                              visitor_at=self.visitor[i] if len(self.visitor) else None)
        return self.handle.render(frame_seed(self.scenario.seed, i, stream))

    def optical(self, radiance: np.ndarray) -> np.ndarray:
        """Radiance after the diffraction PSF (if enabled)."""
        from .imaging import apply_psf
        return apply_psf(radiance, self.psf) if self.psf is not None else radiance

    def digitise(self, i: int, radiance: np.ndarray) -> np.ndarray:
        """Camera digital numbers (uint16) of frame ``i`` from its raw radiance (the lamp
        and the camera with their faults: simbench.exposure)."""
        rng = np.random.default_rng(frame_seed(self.scenario.seed, i, STREAM_CAMERA))
        return self.exposure.digitise(i, self.optical(radiance), self.background, rng,
                                      noise=self.scenario.render.camera_noise)

    def frame(self, i: int):
        """(adu uint16 (H, W), raw radiance float32 (H, W)) of frame ``i``."""
        rad = self.radiance(i)
        return self.digitise(i, rad), rad


def noise_pair_streams(j: int) -> tuple[int, int]:
    """Random streams of the two renders of noise-check pair ``j``.

    Pair 0 is the frame itself (:data:`STREAM_RENDER`) against
    :data:`STREAM_NOISE_CHECK`, the one pair of manifests before ``n_pairs``;
    pair j >= 1 uses streams ``STREAM_NOISE_PAIRS + 2 j`` and ``+ 2 j + 1``.
    """
    if j == 0:
        return STREAM_RENDER, STREAM_NOISE_CHECK
    return STREAM_NOISE_PAIRS + 2 * j, STREAM_NOISE_PAIRS + 2 * j + 1


def default_noise_pairs(frames: int) -> int:
    """Seed pairs of a dataset's noise check: one per 20 frames, 1 to :data:`NOISE_PAIRS`.

    The check renders its frame twice per pair, so it costs at most ~10 % of
    the dataset's render time (2 x 4 renders for 100 frames); a short
    dataset keeps the single pair it always had.
    """
    return min(NOISE_PAIRS, max(1, int(frames) // 20))


def _check_pairs(pairs, name: str) -> int:
    from scenes.errors import require
    require(isinstance(pairs, (int, np.integer)) and not isinstance(pairs, bool)
            and 1 <= pairs <= NOISE_PAIRS_LIMIT, name, pairs,
            f"must be an integer in [1, {NOISE_PAIRS_LIMIT}]")
    return int(pairs)


def estimate_mc_noise(renderer: FrameRenderer, i: int, radiance: np.ndarray | None = None,
                      pairs: int = NOISE_PAIRS) -> dict:
    """Monte Carlo noise of frame ``i`` against the camera's noise.

    ``pairs`` pairs of renders of the frame, every render with its own seed
    (:func:`noise_pair_streams`), all through the PSF. Per pair j the
    per-pixel MC variance is estimated as var(a_j - b_j) / 2 over a pixel
    class; the reported noise is the root of its mean over the pairs, with a
    leave-one-pair-out (jackknife) standard error (``None`` for one pair):
    for fixed pixel classes it is the pairs' scatter / sqrt(pairs) (delta
    method), and it also covers the classes' dependence on the noise. One pair
    scatters by ~2 % (320x240, 16-48 spp) to ~13 % (640x480, 48 spp
    brightfield: rare bright outliers); the error falls as 1 / sqrt(pairs).

    Reported relative to the background radiance, on the background (pixels
    within 2 % of it in the mean of all the renders, smoothed) and on the
    object (the rest), beside the camera's shot noise at the background level
    and its read noise, as fractions of the background signal, and its shot
    noise at mid grey (half the full well) as a fraction of that signal.

    ``radiance`` is the frame's own raw radiance (the first render of pair 0)
    when the caller has it.
    """
    pairs = _check_pairs(pairs, "pairs")
    bg = renderer.background
    diffs, sums = [], []
    for j in range(pairs):
        sa, sb = noise_pair_streams(j)
        ra = radiance if (j == 0 and radiance is not None) else renderer.radiance(i, sa)
        a = renderer.optical(ra).astype(np.float64)
        b = renderer.optical(renderer.radiance(i, sb)).astype(np.float64)
        diffs.append((a - b) / bg)
        sums.append((a + b) / bg)
    from scipy import ndimage

    def classes(keep):
        """(background, object) pixel masks from the mean of the pairs ``keep``."""
        mean = sum(sums[k] for k in keep) / (2.0 * len(keep))
        # background: flat pixels far from the object (smoothed mean within 2 %)
        is_bg = np.abs(ndimage.uniform_filter(mean, 9) - 1.0) < 0.02
        return is_bg, ~ndimage.binary_dilation(is_bg, iterations=2)

    def variances(keep, mask):
        return np.array([np.var(diffs[k][mask]) / 2.0 for k in keep])

    every = list(range(pairs))
    is_bg, is_obj = classes(every)
    # leave-one-pair-out (jackknife) estimates: the standard error then also
    # covers the pixel classes' own dependence on the noise (small films)
    loo = [classes([k for k in every if k != j]) for j in every] if pairs > 1 else []

    def pooled(c):
        """(noise, its standard error, per-pair noise) of pixel class ``c``; Nones below 16 px."""
        mask = (is_bg, is_obj)[c]
        if mask.sum() < 16:
            return None, None, None
        v = variances(every, mask)
        mc = float(np.sqrt(v.mean()))
        se = None
        if pairs > 1:
            theta = []
            for j, m in enumerate(loo):
                if m[c].sum() < 16:
                    break
                theta.append(np.sqrt(variances([k for k in every if k != j], m[c]).mean()))
            else:
                theta = np.array(theta)
                se = float(np.sqrt((pairs - 1) / pairs * np.sum((theta - theta.mean()) ** 2)))
        return mc, se, [float(np.sqrt(x)) for x in v]

    mc_bg, se_bg, per_bg = pooled(0)
    mc_obj, se_obj, per_obj = pooled(1)
    cam = renderer.scenario.microscope.camera
    e_bg = cam.background_electrons
    shot_bg = 1.0 / np.sqrt(e_bg) if e_bg > 0 else None
    mid = cam.full_well_e / 2.0
    out = {
        "frame": int(i), "spp": renderer.scenario.render.spp, "n_pairs": pairs,
        "mc_noise_background": mc_bg,
        "mc_noise_background_se": se_bg,
        "mc_noise_object": mc_obj,
        "mc_noise_object_se": se_obj,
        "mc_noise_object_p95": float(np.percentile(np.abs(np.concatenate(
            [d[is_obj] for d in diffs])), 95) / np.sqrt(2.0)) if is_obj.sum() >= 16 else None,
        "mc_noise_background_per_pair": per_bg,
        "mc_noise_object_per_pair": per_obj,
        "object_pixels": int(is_obj.sum()),
        "camera_shot_noise_background": shot_bg,
        "camera_shot_noise_mid_grey": float(1.0 / np.sqrt(mid)),
        "camera_read_noise": float(cam.read_noise_e / e_bg) if e_bg > 0 else None,
        "units": "fraction of the unobstructed background signal",
    }
    mc = out["mc_noise_object"] if out["mc_noise_object"] is not None else out["mc_noise_background"]
    cam_noise = np.hypot(shot_bg or 0.0, out["camera_read_noise"] or 0.0) \
        if renderer.scenario.render.camera_noise else 0.0
    out["noise_floor_set_by"] = "renderer" if mc is not None and mc > cam_noise else "camera"
    return out


def software_versions() -> dict:
    import drjit
    import mitsuba
    import scipy
    import simbench
    from .backend import variant
    return {"simbench": simbench.__version__, "mitsuba": mitsuba.__version__,
            "drjit": drjit.__version__, "numpy": np.__version__, "scipy": scipy.__version__,
            "python": platform.python_version(), "variant": variant()}


def dataset_manifest(scenario: Scenario) -> dict:
    """The provenance a dataset of ``scenario`` records (and is resumed by):
    the resolved scenario, its seed and frame count, the renderer
    (:func:`simbench.provenance.renderer_fingerprint`) and software versions."""
    from .provenance import process_renderer
    return {"scenario": scenario.to_dict(), "seed": scenario.seed, "n_frames": scenario.frames,
            "renderer": process_renderer(), "software": software_versions()}


# ------------------------------------------------------------ exposure only
def radiance_source(scenario: Scenario) -> Scenario | None:
    """The scenario whose kept radiance gives ``scenario``'s frames without a render:
    ``scenario`` with its lamp's and camera's faults off and ``render.keep_radiance``
    on, where those are its only faults (they act after the optics and leave the
    radiance, its seeds and its poses as they are); None otherwise."""
    f = scenario.faults
    from scenes.faults import FAULT_GROUPS
    exposure = ("lamp", "camera")     # the groups that act after the optics (simbench.exposure)
    if scenario.render.engine != "ray" or not any(getattr(f, g).active for g in exposure) \
            or any(getattr(f, g).active for g in FAULT_GROUPS if g not in exposure):
        return None
    src = {k: v for k, v in scenario.source.items()}
    src["faults"] = {g: t for g, t in (src.get("faults") or {}).items() if g not in exposure}
    if not src["faults"]:
        del src["faults"]
    src["render"] = {**(src.get("render") or {}), "keep_radiance": True}
    return scenario_from_dict(src, base_dir=scenario.base_dir)


def expose_dataset(scenario: Scenario, source, out_dir: str | Path, progress: bool = False):
    """The dataset of ``scenario`` exposed from ``source``, a complete dataset of
    :func:`radiance_source` (``scenario``) that kept its radiance: each frame is the
    camera's exposure of the kept radiance with ``scenario``'s lamp and camera
    (:meth:`FrameRenderer.digitise`), bit for bit the frame a render gives (the same
    radiance, the same camera and lamp streams), in a fraction of the time. The
    manifest is a render's (scenario, renderer, the source's Monte Carlo noise record,
    which the lamp and the camera do not change) plus ``extra.exposed_from``.
    Resumes like a render."""
    from .dataset import DatasetError, DatasetWriter
    from tqdm import tqdm
    want = radiance_source(scenario)
    if want is None:
        raise ValueError(f"{scenario.name}: only a scenario whose faults are the lamp's and the "
                         "camera's alone can be exposed from another's radiance")
    if not (source.is_complete and source.has_radiance):
        raise DatasetError(f"{source.root}: not a complete dataset with its radiance kept")
    from .dataset import scenario_sha256
    if scenario_sha256(source.scenario) != scenario_sha256(want.to_dict()) \
            or source.manifest.get("renderer") != dataset_manifest(scenario)["renderer"]:
        raise DatasetError(f"{source.root}: not the radiance of {scenario.name} (another scenario "
                           "or another renderer)")
    writer = DatasetWriter(Path(out_dir), dataset_manifest(scenario), scenario.microscope, scenario.cad,
                           keep_radiance=scenario.render.keep_radiance)
    poses = scenario.poses()
    todo = sorted(set(range(scenario.frames)) - writer.valid_frames())
    imager = FrameRenderer(scenario)
    t0 = time.perf_counter()
    for i in tqdm(todo, unit="frame", desc=f"expose {scenario.name}", disable=not progress):
        rad = source.radiance(i)
        writer.write_frame(frame_truth(scenario, poses, i), imager.digitise(i, rad),
                           rad if scenario.render.keep_radiance else None)
    extra = {"render_seconds": time.perf_counter() - t0, "frames_rendered": len(todo), "workers": 1,
             "background_radiance": imager.background, "exposed_from": source.root.name}
    return writer.finalize(dict(source.manifest.get("noise") or {}), extra)


# ------------------------------------------------------------ worker pool
_WORKER: dict = {}


def _init_worker(source: dict, base_dir, threads: int) -> None:
    from .interrupt import ignore_sigint
    ignore_sigint()
    sc = scenario_from_dict(source, base_dir=Path(base_dir) if base_dir else None)
    _WORKER["r"] = FrameRenderer(sc, threads=threads)
    from .provenance import process_renderer
    _WORKER["code"] = process_renderer()["code"]


def _render_in_worker(i: int):
    r = _WORKER["r"]
    adu, rad = r.frame(i)
    return i, adu, (rad if r.scenario.render.keep_radiance else None), _WORKER["code"]


def _check_worker_code(code: str, manifest: dict, out_dir) -> None:
    """A frame rendered by other code than the parent's (the files changed between the
    parent's start and a worker's) is never written."""
    from .dataset import DatasetError
    if code != manifest["renderer"]["code"]:
        raise DatasetError(f"{out_dir}: a render worker runs renderer code {code}, this process "
                           f"{manifest['renderer']['code']} (the frame-shaping code changed while "
                           "rendering): its frames are not written; rerun once the code is settled")


def _render_on_dask_worker(source: dict, base_dir, i: int):
    """Render frame ``i`` on a Dask worker; one FrameRenderer per scenario per worker."""
    import hashlib
    import json as _json
    key = hashlib.sha256(_json.dumps(source, sort_keys=True, default=str).encode()).hexdigest()
    cache = _WORKER.setdefault("dask", {})
    if key not in cache:
        cache.clear()          # one scene at a time per worker process
        sc = scenario_from_dict(source, base_dir=Path(base_dir) if base_dir else None)
        cache[key] = FrameRenderer(sc)
    r = cache[key]
    adu, rad = r.frame(i)
    from .provenance import process_renderer
    return i, adu, (rad if r.scenario.render.keep_radiance else None), process_renderer()["code"]


def _workers(scenario: Scenario, workers: int | None) -> int:
    w = scenario.render.workers if workers is None else workers
    return max(1, (os.cpu_count() or 1) if w == 0 else int(w))


def render_dataset(scenario: Scenario, out_dir: str | Path, workers: int | None = None,
                   progress: bool = True, noise_check: bool = True, dask=None,
                   noise_pairs: int | None = None):
    """Render (or resume) the dataset of ``scenario`` into ``out_dir``.

    Returns the finished :class:`simbench.dataset.Dataset`. Frames already
    on disk whose checksums match are kept; the others are rendered.

    ``dask`` runs the frames on a Dask cluster instead of local processes: a
    ``distributed.Client``, or the address of a running scheduler
    (``"tcp://host:8786"``). Each worker loads the scene once and renders
    the frames it is given; this process writes them, so resume, checksums
    and bit-for-bit identity with a local run hold unchanged (per-frame
    seeds depend on the scenario seed and the frame index only). Dask was
    chosen over Ray: a pure-pip install, a scheduler and workers started
    with one command each (``dask scheduler`` / ``dask worker ADDRESS``) on
    any machines that share the package, and nothing to run for the local
    default.

    ``noise_check`` records the Monte Carlo noise of the sharpest frame in the
    manifest (:func:`estimate_mc_noise`) from ``noise_pairs`` seed pairs,
    by default :func:`default_noise_pairs` of the frame count.

    A scenario with ``render.engine = "wave"`` is rendered by the wave reference
    (:func:`simbench.wave.dataset.render_wave_dataset`) instead, in this process.
    """
    if scenario.render.engine == "wave":
        # the wave reference writes the same format (its manifest names the engine)
        from .wave.dataset import render_wave_dataset, scenario_settings
        if dask is not None:
            from scenes.errors import ConfigError
            raise ConfigError("dask", str(dask), "the wave engine renders in this process only")
        return render_wave_dataset(scenario, out_dir, scenario_settings(scenario), progress=progress)
    n_pairs = default_noise_pairs(scenario.frames) if noise_pairs is None else \
        _check_pairs(noise_pairs, "noise_pairs")
    from .backend import init
    init()
    from .dataset import DatasetWriter
    from tqdm import tqdm
    out_dir = Path(out_dir)
    manifest = dataset_manifest(scenario)
    writer = DatasetWriter(out_dir, manifest, scenario.microscope, scenario.cad,
                           keep_radiance=scenario.render.keep_radiance)
    poses = scenario.poses()
    todo = sorted(set(range(scenario.frames)) - writer.valid_frames())
    n_workers = min(_workers(scenario, workers), max(1, len(todo)))
    t0 = time.perf_counter()
    bar = tqdm(total=scenario.frames, initial=scenario.frames - len(todo), unit="frame",
               desc=f"render {scenario.name}", disable=not progress, smoothing=0.1)
    local = None
    try:
        if dask is not None:
            from distributed import Client, as_completed
            client = dask if isinstance(dask, Client) else Client(dask)
            n_workers = max(1, len(client.scheduler_info().get("workers", {})))
            try:
                futs = [client.submit(_render_on_dask_worker, scenario.source,
                                      str(scenario.base_dir) if scenario.base_dir else None, i,
                                      pure=False) for i in todo]
                for fut in as_completed(futs):
                    i, adu, rad, code = fut.result()
                    _check_worker_code(code, manifest, out_dir)
                    writer.write_frame(frame_truth(scenario, poses, i), adu, rad)
                    bar.update(1)
                    fut.release()
            finally:
                if not isinstance(dask, Client):
                    client.close()
        elif n_workers <= 1 or len(todo) <= 1:
            local = FrameRenderer(scenario)
            for i in todo:
                adu, rad = local.frame(i)
                writer.write_frame(frame_truth(scenario, poses, i), adu,
                                   rad if scenario.render.keep_radiance else None)
                bar.update(1)
        else:
            threads = max(1, (os.cpu_count() or 1) // n_workers)
            ctx = mp.get_context("spawn")
            with ctx.Pool(n_workers, initializer=_init_worker,
                          initargs=(scenario.source, str(scenario.base_dir) if scenario.base_dir else None,
                                    threads)) as pool:
                for i, adu, rad, code in pool.imap_unordered(_render_in_worker, todo):
                    _check_worker_code(code, manifest, out_dir)
                    writer.write_frame(frame_truth(scenario, poses, i), adu, rad)
                    bar.update(1)
    except KeyboardInterrupt:
        # the frames written so far are in the journal, checksummed: a rerun resumes
        from .interrupt import Stopped
        bar.close()
        raise Stopped(f"stopped after {len(writer.valid_frames(from_disk=True))} of {scenario.frames} frames "
                      f"of {scenario.name} ({out_dir}); rerun the same command to resume") from None
    finally:
        bar.close()
    elapsed = time.perf_counter() - t0
    noise = {}
    if noise_check:
        local = local or FrameRenderer(scenario)
        depth_c = np.abs(poses.t[:, 2] - poses.focal_z)
        k = int(np.argmin(depth_c))  # the sharpest frame shows the most edge noise
        noise = estimate_mc_noise(local, k, pairs=n_pairs)
    extra = {"render_seconds": elapsed, "frames_rendered": len(todo), "workers": n_workers,
             "background_radiance": (local.background if local else None)}
    return writer.finalize(noise, extra)
