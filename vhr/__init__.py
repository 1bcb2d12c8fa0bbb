"""vhr: recording, reconstructing and relighting virtual humans on Mitsuba 3 and Dr.Jit.

Implements Huynh, "Recording, Reconstructing, and Relighting Virtual Humans" (USC 2021):
a simulated light stage (``vhr.stage``, ``vhr.render``), a digital human with exact
ground truth (``vhr.subject``), the LED dome's HID controller (``vhr.hardware``) and the
reconstruction (``vhr.recon``, ch. 3), mesoscopic detail (``vhr.meso``, ch. 4) and
relighting (``vhr.relight``, ch. 5) pipelines.

Importing ``vhr`` is cheap: Mitsuba is imported and its variant set only when a
function that renders is called (``vhr.backend.init``).

Units: metres everywhere (the dome's 8 m diameter, subject geometry); displacement
maps are stored in millimetres, as the seed reports them.
"""

__version__ = "0.1.0"


def register_plugins() -> None:
    """Register vhr's Mitsuba plugins (the ``vhr_olat`` integrator) for the current variant.

    Call it after ``mi.set_variant(...)`` to load scenes that name them (``mi.load_file`` on
    an exported scene); vhr's own renders call it through :func:`vhr.backend.init`.
    """
    from vhr.plugins import register

    register()
