# The chapter 3 capture "LED sphere" (seed 3.6) whose flat-lit static blue light is
# vhr's default capture pattern. The seed does not give its layout; this approximates
# a Light Stage X class sphere: 346 LEDs on a 2.5 m sphere, one LED per condition,
# 2 cm disks facing the centre. Drive it with the flat pattern for capture.
name: capture-sphere
description: ch. 3 capture sphere (flat blue light), approx. 346 LEDs on a 2.5 m sphere
seed_section: "3.6"
n_leds: 346
diameter: 2.5
n_conditions: 346
layout: fibonacci
led_radius: 0.02
led_radiance: null  # auto: the dome fully on lights the centre like a uniform environment of radiance 1
seed: 0
min_elevation_deg: -90.0
default_pattern: flat
color: [0.0, 0.0, 1.0]
