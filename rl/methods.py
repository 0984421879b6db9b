"""The learned methods of the paper's tables, each a :class:`~rl.ppo_lag.TrainConfig` preset.

| method     | radii in the tokens | Lagrangian (cost limit) | reward     | predictor |
|------------|---------------------|-------------------------|------------|-----------|
| ours-cv    | yes                 | yes                     | paper      | CV        |
| ours-gst   | yes                 | yes                     | paper      | GST       |
| rl-aci     | yes                 | no                      | paper      | CV        |
| rl-noaci   | no                  | no                      | paper      | CV        |
| crowdnavpp | no                  | no                      | CrowdNav++ | CV        |

The ablations use the CV predictor so that each differs from ``ours-cv`` in one thing only (the paper
builds them on GST, as CrowdNav++ does; ``--set env.predictor=gst`` trains that variant).
"""

from __future__ import annotations

METHOD_PRESETS: dict[str, dict] = {
    "ours-cv": {"env": {"predictor": "cv", "use_radii": True}, "lagrangian": True},
    "ours-gst": {"env": {"predictor": "gst", "use_radii": True}, "lagrangian": True},
    "rl-aci": {"env": {"predictor": "cv", "use_radii": True}, "lagrangian": False},
    "rl-noaci": {"env": {"predictor": "cv", "use_radii": False}, "lagrangian": False},
    "crowdnavpp": {"env": {"predictor": "cv", "use_radii": False, "reward": "crowdnavpp"}, "lagrangian": False},
}
"""TrainConfig overrides per learned method (``method`` is set to the key)."""
