# A Light Stage 5 style sphere: 156 LEDs on a 2 m sphere, one LED per condition (OLAT).
# LEDs are 2 cm disks facing the centre.
name: ls-156
description: 156 LEDs on a 2 m sphere, one per condition
seed_section: "3.6"
n_leds: 156
diameter: 2.0
n_conditions: 156
layout: fibonacci
led_radius: 0.02
led_radiance: null  # auto: the dome fully on lights the centre like a uniform environment of radiance 1
seed: 0
min_elevation_deg: -90.0
