"""The light stage: dome geometry, LED banks, lighting patterns, camera rigs, timing.

Presets (``ndt-931``, ``ndt-146``, ``ls-156``, ``capture-sphere``; rigs ``mvs-12`` and
``ndt-50``) live as YAML in ``scenes/`` and load with :func:`vhr.stage.presets.load_stage`
and :func:`vhr.stage.presets.load_rig`.
"""

from vhr.stage.dome import Dome, fibonacci_sphere, geodesic_sphere, group_leds
from vhr.stage.patterns import Pattern

__all__ = ["Dome", "Pattern", "fibonacci_sphere", "geodesic_sphere", "group_leds"]
