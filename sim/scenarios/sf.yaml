name: sf
description: >-
  Out-of-distribution: as default, but every human follows social force (A = 2, B = 1, KI = 1) instead of ORCA.
humans:
  policy: social_force
