name: default
description: >-
  In-distribution (the paper's training setting): 20 ORCA humans crossing a circle of radius 6*sqrt(2) m,
  radius U(0.3, 0.5) m, preferred speed U(0.5, 1.5) m/s, random goal changes every 5 s, humans replaced on
  reaching their goal; the robot is invisible to them.
