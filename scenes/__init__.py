"""Stage and rig presets (YAML), shipped with vhr; read through ``vhr.stage.presets``."""
