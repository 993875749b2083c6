"""Robustness campaigns: missions x controllers x randomized factors, flown in process on
all cores or on a Ray cluster (``uam-offboard campaign``, docs/campaigns.md).

- :mod:`.spec`: the campaign file, factors and their distributions, seeded draws;
- :mod:`.adapter`: ``fly_run(RunSpec) -> dict``, the one place a run is flown;
- :mod:`.execute`: local processes or Ray, JSON lines streamed to disk, resume;
- :mod:`.analysis`: per-controller statistics, factor ranking, figures, report.md;
- :mod:`.cli`: the command.
"""

from uam_offboard.campaign.spec import CampaignSpec, RunSpec, load_spec

__all__ = ["CampaignSpec", "RunSpec", "load_spec"]
