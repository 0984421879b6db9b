name: rushing
description: >-
  Out-of-distribution: as default, but 20% of humans (drawn at spawn, replacements included) rush with
  preferred and maximum speed 2.0 m/s.
humans:
  rushing_fraction: 0.2
  rushing_speed: 2.0
