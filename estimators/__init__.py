"""The paper's estimators and better ones, on plain arrays.

Imports numpy/scipy/OpenCV/scikit-image and the camera and geometry of
:mod:`scenes` only, never :mod:`simbench` or Mitsuba: the same code runs on
frames from a real microscope.
"""
