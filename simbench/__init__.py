"""The bench: Mitsuba scene and telecentric defocus sensor, image formation,
rendering engine, datasets, metrics, harness, ablation, reports, CLI.

Importing :mod:`simbench` does not import Mitsuba; :mod:`simbench.backend`
does that, after pointing Dr.Jit at a suitable libLLVM.
"""
__version__ = "0.1.0"
