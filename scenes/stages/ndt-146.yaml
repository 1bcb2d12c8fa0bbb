# The same 931 LEDs as ndt-931 (same layout parameters, hence identical positions)
# grouped into 146 conditions of 6-7 LEDs: the 2015 OLAT basis (seed 5.3.4).
name: ndt-146
description: the 931 LEDs of ndt-931 grouped into 146 conditions (seed 5.3.4)
seed_section: "5.3.4"
n_leds: 931
diameter: 8.0
n_conditions: 146
layout: fibonacci
led_radius: 0.05
led_radiance: null  # auto: the dome fully on lights the centre like a uniform environment of radiance 1
seed: 0
min_elevation_deg: -90.0
