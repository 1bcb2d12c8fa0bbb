"""Chapter 3 of the seed: multi-view stereo on a consistent face topology.

The data-independent math of the reconstruction, one module per step (sections of
Huynh 2021, ch. 3):

- :mod:`vhr.recon.triangulation` (3.3.1, 3.4.2 eq 3.1/3.2): weighted ray intersection,
  DLT and robust multi-view triangulation of landmarks.
- :mod:`vhr.recon.confidence` (3.4.2): flow confidences (matching cost, round trip,
  epipolar, visibility, (n . d)^2) and the 20 degree head-rotation skip.
- :mod:`vhr.recon.warp` (3.4.1): smooth image-space warp fields, optical flow (DIS or
  DeepFlow) and their concatenation.
- :mod:`vhr.recon.dense_mesh` (3.4.3): the 512 x 512 UV-grid dense mesh.
- :mod:`vhr.recon.laplacian` (3.4.4 eq 3.3): surface and volumetric Laplacians, the
  constrained solve and ARAP local rotations.
- :mod:`vhr.recon.eyes` (3.4.5): rigid eyeballs, the eyelid barrier, pupil direction.
- :mod:`vhr.recon.pca` (3.5): rigid (Procrustes) fits, rotation and translation
  alignment, PCA dimension reduction.
- :mod:`vhr.recon.landmarks` (3.3.1): dlib detection, similarity registration and the
  Laplacian fit of the template to 3D landmarks.

The pipeline built on them (one file per step):

- :mod:`vhr.recon.captures` (3.2, 3.6): capture folders (images + OpenCV/JSON/COLMAP
  calibration), simulated captures, templates.
- :mod:`vhr.recon.correspond` (3.4.1): z-buffer rasterisation, rasterised correspondences,
  complete flow fields.
- :mod:`vhr.recon.update` (3.4.2): stereo and reference cues, confidences, eq 3.2.
- :mod:`vhr.recon.regularize` (3.4.4): eq 3.3 on the head with its tetrahedra.
- :mod:`vhr.recon.eyefit` (3.4.5): the eyeball step.
- :mod:`vhr.recon.pipeline` (3.3.1 + 3.4): landmarks -> registration -> Laplacian fit ->
  5 warping iterations.
- :mod:`vhr.recon.inverse` (after 3.4, on the capture of 3.6): inverse-rendering refinement
  of the warped mesh with Mitsuba LargeSteps, one job per submodule.
- :mod:`vhr.recon.flow_pairs` (3.4.1): image pairs with a known flow, to validate flows.

Whole performances (3.3.3-3.3.6, 3.5; docs/sequence.md):

- :mod:`vhr.recon.performance`: performance folders (a capture folder per frame, exact
  ground truth), simulated from :mod:`vhr.subject.sequence`.
- :mod:`vhr.recon.frames_parallel`: per-frame work on Ray (or a plain loop), resumable.
- :mod:`vhr.recon.sequence_pose` (3.3.3, 3.3.5, 3.5): phases 3 and 5 on arrays, the
  Procrustes baseline; :mod:`vhr.recon.sequence_metrics`: pose, pivot, jitter, drift scores.
- :mod:`vhr.recon.sequence` (3.3.3-3.3.5): phases 2-5 over a performance, the
  sequential-tracking baseline, the per-frame textures of phase 6.
- :mod:`vhr.recon.evaluate_sequence`, :mod:`vhr.recon.sequence_report`:
  ``vhr recon evaluate-sequence`` and the sequence's HTML page.
- :mod:`vhr.recon.metrics`, :mod:`vhr.recon.evaluate`, :mod:`vhr.recon.report`: errors
  against exact geometry, ``vhr recon evaluate`` and its HTML page; :mod:`vhr.commands.recon`
  (``vhr recon``). Method notes: docs/recon.md; numbers: docs/results.md.

Length units. Geometry is in metres (docs/CONTRACTS.md). The seed states three constants
whose length unit it does not give: the epipolar strictness lambda = 500 (applied to a
squared ray distance), the barrier exponent 10 in f(a, b) = (a - b)^2 exp(10 (b - a)),
and the Tukey cut of 1 cm. vhr reads the first two in centimetres
(:data:`SEED_LENGTH_UNIT_M`), the unit of the third: lambda = 500 / cm^2 puts the 1/e
point of the epipolar factor at 0.45 mm (about 3 pixels of the seed's 2048 px cameras on a
face), where metres (4.5 cm) would accept every match and millimetres (0.045 mm) would
reject all but sub-pixel ones; exp(10 (b - a)) per cm grows by e for every millimetre of
eyelid penetration. Every function takes the unit as a parameter.
"""

from __future__ import annotations

#: Length unit (in metres) in which vhr reads the seed's unitless length constants.
SEED_LENGTH_UNIT_M: float = 0.01

__all__ = ["SEED_LENGTH_UNIT_M"]
