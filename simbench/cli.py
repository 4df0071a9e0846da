"""The ``simbench`` command line.

    simbench render SCENARIO --out DIR [--frames N] [--resolution WxH] [--spp N]
                                       [--workers N] [--seed N] [--no-noise-check]
    simbench presets                  list the bundled scenario presets
    simbench main [--out DIR]         the README's main job: render the
                                      embedded default scenario and summarise it
    simbench info DATASET             summarise a dataset (frames, noise, checksums)

Bad input ends with a non-zero exit status and a one-line reason.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["main", "build_parser"]

DEFAULT_CACHE = Path("cache")


def _resolution(text: str) -> tuple[int, int]:
    try:
        w, h = text.lower().split("x")
        return int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--resolution {text!r}: expected WIDTHxHEIGHT, e.g. 640x480")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="simbench", description="Micro-gear microscope bench: render "
                                "refractive micro-gears under a telecentric defocus camera, with "
                                "exact ground truth.")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("render", help="render a scenario into a dataset directory",
                       description="Render (or resume) a scenario's dataset. A killed render "
                       "resumes where it stopped; frames failing their checksum are re-rendered.")
    r.add_argument("scenario", help="scenario TOML file or bundled preset name")
    r.add_argument("--out", required=True, type=Path, help="dataset directory")
    r.add_argument("--frames", type=int, help="override the number of frames")
    r.add_argument("--resolution", type=_resolution, help="override WIDTHxHEIGHT")
    r.add_argument("--spp", type=int, help="override samples per pixel")
    r.add_argument("--workers", type=int, help="render processes (0 = one per core)")
    r.add_argument("--seed", type=int, help="override the seed")
    r.add_argument("--no-noise-check", action="store_true",
                   help="skip the Monte Carlo noise estimate (one extra frame render)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    sub.add_parser("presets", help="list bundled scenario presets")
    m = sub.add_parser("main", help="the main job: render the embedded default and summarise it")
    m.add_argument("--out", type=Path, default=DEFAULT_CACHE / "smoke", help="dataset directory")
    m.add_argument("--workers", type=int, help="render processes (0 = one per core)")
    i = sub.add_parser("info", help="summarise a dataset")
    i.add_argument("dataset", type=Path)
    return p


def _load(args):
    from scenes.scenario import load_scenario
    sc = load_scenario(args.scenario)
    res = getattr(args, "resolution", None)
    return sc.with_overrides(frames=args.frames, seed=args.seed, spp=args.spp, resolution=res)


def _summary(ds) -> str:
    n = ds.manifest.get("noise") or {}
    lines = [f"dataset {ds.root}: {len(ds)} frames, {ds.microscope.camera.width}x"
             f"{ds.microscope.camera.height} px, {ds.microscope.um_per_px:.4f} um/px"]
    if n:
        lines.append(
            "noise (fraction of background): Monte Carlo {mo:.4f} on the object, {mb:.4f} on the "
            "background; camera shot {cs:.4f}, read {cr:.4f}; floor set by the {who}".format(
                mo=n.get("mc_noise_object") or float("nan"), mb=n.get("mc_noise_background") or float("nan"),
                cs=n.get("camera_shot_noise_background") or float("nan"),
                cr=n.get("camera_read_noise") or float("nan"), who=n.get("noise_floor_set_by")))
    extra = ds.manifest.get("extra") or {}
    if extra.get("render_seconds") is not None and extra.get("frames_rendered"):
        s = extra["render_seconds"] / extra["frames_rendered"]
        lines.append(f"render: {extra['frames_rendered']} frames in {extra['render_seconds']:.1f} s "
                     f"({s:.2f} s/frame, {extra.get('workers')} workers)")
    return "\n".join(lines)


def _cmd_render(args) -> int:
    from simbench.render import render_dataset
    sc = _load(args)
    ds = render_dataset(sc, args.out, workers=args.workers, progress=not args.quiet,
                        noise_check=not args.no_noise_check)
    print(_summary(ds))
    return 0


def _cmd_main(args) -> int:
    from scenes.scenario import load_scenario
    from simbench.render import render_dataset
    sc = load_scenario("smoke")
    ds = render_dataset(sc, args.out, workers=args.workers)
    print(_summary(ds))
    print(f"frames: {Path(args.out) / 'frames'}  manifest: {Path(args.out) / 'manifest.json'}")
    return 0


def _cmd_info(args) -> int:
    from simbench.dataset import Dataset
    ds = Dataset(args.dataset)
    bad = ds.verify()
    print(_summary(ds))
    print(f"checksums: {'all frames match' if not bad else f'{len(bad)} frames FAIL: {bad[:10]}'}")
    return 0 if not bad else 1


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from scenes.errors import ConfigError
    try:
        if args.command == "render":
            return _cmd_render(args)
        if args.command == "main":
            return _cmd_main(args)
        if args.command == "info":
            return _cmd_info(args)
        if args.command == "presets":
            from scenes.scenario import list_presets, preset_path
            import tomllib
            for name in list_presets():
                d = tomllib.loads(preset_path(name).read_text())
                print(f"{name:24s} {d.get('description', '')}")
            return 0
    except ConfigError as exc:
        print(f"simbench: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # one line, never a traceback, for expected failures
        from simbench.backend import BackendError
        from simbench.dataset import DatasetError
        if isinstance(exc, (BackendError, DatasetError, FileNotFoundError)):
            print(f"simbench: error: {exc}", file=sys.stderr)
            return 2
        raise
    return 1


if __name__ == "__main__":
    sys.exit(main())
