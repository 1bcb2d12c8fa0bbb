# The New Dimensions in Testimony light stage (seed 5.2.1): 931 LEDs on an 8 m dome,
# grouped into 41 lighting conditions of about 22 LEDs each (29 banks of 23, 12 of 22).
# The LED layout is a Fibonacci spiral over the full sphere (the real dome's floor
# lights included); each LED is a 5 cm disk facing the centre, a small source at 4 m.
name: ndt-931
description: 931 LEDs on an 8 m dome, 41 conditions of ~22 LEDs (seed 5.2.1)
seed_section: "5.2.1"
n_leds: 931
diameter: 8.0
n_conditions: 41
layout: fibonacci
led_radius: 0.05
led_radiance: null  # auto: the dome fully on lights the centre like a uniform environment of radiance 1
seed: 0
min_elevation_deg: -90.0
