name: groups
description: >-
  Out-of-distribution: 28 people walk in cohesive groups of 3 to 5, side by side across their heading
  with 0.1 m between neighbours (a wall 2-4 m wide that turns with the group at every goal change),
  sharing speed, goal and goal changes, each group at its own preferred speed (0.5-1.5 m/s); ORCA keeps
  strangers apart, members walk shoulder to shoulder. The paper describes its groups scenario in one
  sentence and ships no code: this design is calibrated so that the authors' ORCA baseline (orca-paper)
  loses about what it loses in the paper (5 seeds x 250 episodes: SR 71.92 -> 52.88, CR 20.08 -> 34.24;
  paper 67.84 -> 49.44, 27.52 -> 46.72).
humans:
  num: 28
  orca_pref_speed: null
  groups:
    size_range: [3, 5]
    formation: abreast
    member_gap: 0.1
    cohesion_gain: 1.5
    member_safety_space: 0.0
    # Every member kept spawn_margin clear of the robot and of other groups, as for people who walk
    # alone. Until December 21, 2026 the built-in spawned with "centre", which a line of 4 or 5 can
    # outgrow (4 of the 1,250 episodes of seeds 0-4 started with someone on the robot); the results
    # page's groups cells were rerun with this rule.
    spawn_clearance: formation
