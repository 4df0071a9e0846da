"""A wave-optical reference: scalar multislice under Koehler illumination.

The ray renderer (Mitsuba, then an incoherent Airy PSF) forms the bench's
frames; this package forms the same microscope's image from a scalar wave
model, to check the ray renderer against (``tools/wave_crosscheck.py``,
``results/wave/``). numpy/scipy FFTs only.

- :mod:`.propagate`: the angular-spectrum propagator of a homogeneous medium
  (exact for the scalar field: every plane wave's own kz, evanescent waves
  decaying), for a field written as an envelope times a tilted carrier.
- :mod:`.condenser`: Koehler illumination as an incoherent sum of plane waves
  filling the condenser NA (a sunflower lattice of the disk, equal weights).
- :mod:`.voxelise`: the object's refractive index, slice by slice, from the
  same mesh and pose as the ray renderer's (area coverage per pixel).
- :mod:`.multislice`: the field through the index volume (split-step beam
  propagation, water as the reference medium), then the objective: its pupil
  cuts at the NA, defocus is a propagation of the exit field, the intensity
  is integrated over each pixel. A whole stage scan of a rigid object costs
  one multislice run per illumination angle.
- :mod:`.stack`: a scenario's frames (one pose, many stage positions) as the
  ray renderer's dataset would hold them, relative to the unobstructed
  background, before the camera.

Approximations (what each costs):

- **Scalar field.** No polarisation: at the objective's NA 1.25 in water
  (70 deg) the s and p components of high-angle light focus differently;
  the scalar model misses that, as the ray renderer's uniform pupil does.
- **Forward scattering only.** The split-step method propagates towards the
  objective; reflections (Fresnel reflection at the faces, total internal
  reflection at the side walls) are lost, where the ray renderer keeps the
  branches its ``reflection`` option asks for. The gear's index step is
  0.19: normal-incidence reflectance 0.4 %, but rays meeting a vertical side
  wall at grazing incidence are reflected in full by the ray renderer.
- **Thin slices.** Each slice is a phase screen exp(i k0 (n - n_w) dz) between
  exact propagations in water (symmetric split, second order in dz): light
  crossing a wall at a steep angle accumulates its phase along z, not along
  its path; tests/simbench/test_wave.py measures the slice-thickness error.
- **The slide.** Glass and IP-L are index matched: the propagation stops at
  the slide's top face and the exit field is imaged from there; the
  water-to-glass Fresnel transmission of the light that left the object
  through water (a few per cent at the highest angles) is not applied.
- **Finite illumination sampling.** A finite set of condenser directions
  stands for the continuous cone: features farther apart than about
  lambda / (NA_c * sqrt(pi / M)) keep some spurious mutual coherence;
  the cross-check reports how much the image moves from M to 2M.
- **Periodic field.** FFTs make the field periodic; a guard band around the
  camera's field keeps the gear's replicas away from it.
"""
