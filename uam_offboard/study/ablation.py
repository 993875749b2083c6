"""The ablation table of the study (issue 15 item 1): every candidate cause of a deviation
from the paper's Tables 3-5 switched one at a time, each row measured.

``uam-offboard reproduce --ablations`` runs the ``full`` variant (the paper's setting) once
per row of :data:`ABLATIONS` and puts the tables in the JSON (key ``ablations``) and in the
report. A row changes exactly one thing against ``baseline`` (the published reading).
"""

from __future__ import annotations

from dataclasses import dataclass

from uam_offboard.study.runner import StudyOptions

__all__ = ["Ablation", "ABLATIONS", "ablation_tables"]


@dataclass(frozen=True)
class Ablation:
    name: str
    cause: str
    options: StudyOptions
    what: str


ABLATIONS = (
    Ablation("baseline", "-", StudyOptions(), "the study as published in docs/reproduce.md"),
    Ablation("tilt_1deg", "tilt limit and attitude coupling", StudyOptions(max_tilt_deg=1.0),
             "desired attitude limited to 1 deg: the M12 coupling the position law ignores "
             "(Eq. 15) is not excited"),
    Ablation("cmd_filter_300", "command filter", StudyOptions(cmd_filter_wn_rad_s=300.0),
             "attitude command filter at 300 rad/s instead of 60"),
    Ablation("metric_settle", "metric window", StudyOptions(metric="settle"),
             "convergence = last exit from the band (metrics.py, 'settle') instead of the first "
             "entry after the peak"),
    Ablation("ss_settle", "metric window (steady state)", StudyOptions(ss_window="settle"),
             "steady-state window opens at the last exit from the 5 %-of-peak band (metrics.py, "
             "'settle') instead of the error's arrival at its steady level"),
    Ablation("arm_held", "arm geometry", StudyOptions(arm="held"),
             "the arm at rest, hanging, instead of the Section 5 swing"),
    Ablation("arm_massless", "arm geometry", StudyOptions(arm="massless"),
             "no arm at all (link masses and inertias 0): M12 = 0, Eq. 15 exact"),
    Ablation("dist_body", "disturbance reading", StudyOptions(disturbance_frame="body"),
             "Eq. (40) as body-frame torques (mapped by Q^T, Eq. 2) instead of Euler-coordinate torques"),
    Ablation("no_feedforward", "reference feed-forward (reading of Eq. 16-18)",
             StudyOptions(feedforward=False),
             "regulation form: e_dot = -p_dot and no p_ddot_d (only the spiral has them)"),
    Ablation("smpid_ki25", "SMPID integral pole (tuning; ref. 23 gives no gains)",
             StudyOptions(smpid_kp_ki=(10.0, 25.0)),
             "SMPID kp = 10, ki = 25: both surface roots at -5 rad/s instead of -0.54 and -7.5"),
    Ablation("ngftsm_beta_0.05", "NGFTSM fast-terminal gain (Table 2's 1/400 leaves it idle)",
             StudyOptions(ngftsm_beta=0.05),
             "NGFTSM/CNGFTSM Lambda = 1/0.05 instead of 1/400: the |e|^(5/3) term does work"),
    Ablation("dt_0.5ms", "integration step", StudyOptions(dt_s=5e-4),
             "RK4 and control at 2 kHz instead of 1 kHz"),
    Ablation("paper_readings", "combined: the readings the paper's figures support",
             StudyOptions(feedforward=False, smpid_kp_ki=(10.0, 25.0)),
             "not one cause: the regulation form + SMPID (10, 25) together (with 'reach')"),
)

METRICS = ("convergence_time_s", "steady_state_error_m", "robustness_error_m")


def ablation_tables(results) -> dict:
    """{ablation name: {"cause", "what", metric: {scenario: {controller: value}}}} from
    the TaskResults of a run_study over the options of ABLATIONS (variant ``full``)."""
    by_opt = {a.options: a for a in ABLATIONS}
    out: dict = {}
    for r in results:
        a = by_opt[r.task.options]
        row = out.setdefault(a.name, {"cause": a.cause, "what": a.what,
                                      **{m: {} for m in METRICS}, "diverged": []})
        for m in METRICS:
            row[m].setdefault(r.task.scenario, {})[r.task.controller] = r.metrics[m]
        if r.diverged:
            row["diverged"].append(f"{r.task.scenario}/{r.task.controller}")
    return {a.name: out[a.name] for a in ABLATIONS if a.name in out}
