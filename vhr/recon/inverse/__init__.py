"""Inverse-rendering refinement of a warped head mesh (design card: "template meshes,
displacement maps, albedo ... are Mitsuba parameters, optimized with Dr.Jit autodiff").

It refines the output of the appearance-driven deformation (seed 3.3.4 and 3.4: the
consistent-topology mesh warped onto a frame) against the capture of seed 3.6: monochrome
views under flat static blue light. The vertex positions are optimized through
``mi.ad.LargeSteps`` (Nicolet et al. 2021), jointly with a per-vertex albedo; the light is
known. docs/recon.md describes the method and what the loss can and cannot see.

One job per module:

- :mod:`~vhr.recon.inverse.config`: :class:`RefineConfig`, :class:`RefineResult`;
- :mod:`~vhr.recon.inverse.inputs`: input checks, images resized to the render width;
- :mod:`~vhr.recon.inverse.light`: the dome pattern as emitters (:func:`pattern_envmap`);
- :mod:`~vhr.recon.inverse.scene`: the differentiable scene (:func:`build_refine_scene`);
- :mod:`~vhr.recon.inverse.subdivision`: :func:`midpoint_subdivision` (albedo carrier);
- :mod:`~vhr.recon.inverse.visibility`: vertices a camera sees (Mitsuba ray casts);
- :mod:`~vhr.recon.inverse.albedo`: the closed-form start :func:`estimate_albedo`;
- :mod:`~vhr.recon.inverse.parametrization`: :class:`MeshParametrization` (LargeSteps);
- :mod:`~vhr.recon.inverse.masks`: :func:`region_masks` (loss masks away from silhouettes);
- :mod:`~vhr.recon.inverse.optimize`: the loop, :func:`refine`;
- :mod:`~vhr.recon.inverse.gradients`: :func:`refine_gradients`, the same against the
  cross-polarized spherical-gradient capture (issue 17: the light stage's shape cue);
- :mod:`~vhr.recon.inverse.normal_fit`: :func:`refine_normals`, the mesh fitted to the
  gradient capture's photometric normals by linear least squares (Nehab et al. 2005);
- :mod:`~vhr.recon.inverse.baseline`: :func:`largesteps_baseline` (equal wall time);
- :mod:`~vhr.recon.inverse.perturb`: :func:`smooth_offsets` for experiments.

The error metric is :func:`vhr.recon.metrics.geometry_errors_mm` (re-exported here).
"""

from vhr.recon.inverse.albedo import estimate_albedo
from vhr.recon.inverse.baseline import largesteps_baseline
from vhr.recon.inverse.config import RefineConfig, RefineResult
from vhr.recon.inverse.gradients import refine_gradients
from vhr.recon.inverse.light import pattern_envmap
from vhr.recon.inverse.masks import region_masks
from vhr.recon.inverse.normal_fit import NormalFitConfig, NormalFitResult, refine_normals
from vhr.recon.inverse.optimize import refine
from vhr.recon.inverse.parametrization import MeshParametrization
from vhr.recon.inverse.perturb import smooth_offsets
from vhr.recon.inverse.scene import build_refine_scene
from vhr.recon.inverse.subdivision import midpoint_subdivision
from vhr.recon.metrics import geometry_errors_mm

__all__ = ["MeshParametrization", "NormalFitConfig", "NormalFitResult", "RefineConfig", "RefineResult", "build_refine_scene", "estimate_albedo",
           "geometry_errors_mm", "largesteps_baseline", "midpoint_subdivision", "pattern_envmap", "refine", "refine_gradients", "refine_normals",
           "region_masks", "smooth_offsets"]
