"""The words people read for the names in code: one plain label, its unit and a short
explanation for every metric, recipe field, controller gain and statistic.

Pages, the PDF and the problem messages a person reads take their labels from here, so that a
name like ``force_rms_error_n`` appears on a screen as "force error, RMS (N)" everywhere, and
the explanation behind it (a ``title`` on hover, or a note under a table) is written once.
The API's JSON keeps the code names: programs read those.

Units are the ones the API, the files and the screens speak (mm, s, N, rad, rpm, bar); a
recipe field's words, unit and range are declared once with the field
(:mod:`app.services.recipe_fields`).
"""

from __future__ import annotations

from dataclasses import dataclass

from app.services import recipe_fields
from app.services.recipe_ranges import RANGES

__all__ = [
    "CONTROLLERS",
    "FIELDS",
    "GAINS",
    "METRICS",
    "REMOVAL",
    "STATISTICS",
    "Label",
    "caption",
    "field_hint",
    "field_label",
    "gain_label",
]


@dataclass(frozen=True)
class Label:
    """``text`` in words, ``unit`` ("" for none), ``hint``: what it means, in a sentence."""

    text: str
    unit: str = ""
    hint: str = ""

    @property
    def caption(self) -> str:
        """``force error, RMS (N)``: the text with its unit, as a table header says it."""
        return f"{self.text} ({self.unit})" if self.unit else self.text


#: The job metrics (core.metrics.METRIC_NAMES), in words. The definitions are docs/reports.md,
#: "Metrics".
METRICS: dict[str, Label] = {
    "samples": Label("control ticks recorded", "", "ticks of the control loop in the telemetry"),
    "force_rms_error_n": Label(
        "force error, RMS",
        "N",
        "root mean square of measured − desired force over the polish phase",
    ),
    "force_max_abs_error_n": Label(
        "force error, largest", "N", "largest |measured − desired force| in the polish phase"
    ),
    "force_peak_n": Label(
        "peak force at first contact", "N", "largest force from touching to the settled polish"
    ),
    "force_overshoot_pct": Label(
        "force overshoot", "%", "how far the peak went above the set force, per cent of it"
    ),
    "settling_time_s": Label(
        "settling time",
        "s",
        "from first contact until the force stays within 2 % of the set force",
    ),
    "contact_lost_s": Label(
        "time without contact", "s", "time in the polish phase with no force on the part"
    ),
    "path_rms_error_mm": Label(
        "path deviation, RMS", "mm", "sideways distance from the planned path over the polish"
    ),
    "path_max_error_mm": Label(
        "path deviation, largest", "mm", "largest sideways distance from the planned path"
    ),
    "speed_rms_error_pct": Label(
        "speed error, RMS", "%", "tool speed against the planned cruise speed, per cent"
    ),
    "loop_period_p50_us": Label("control period, median", "µs", "half the ticks took longer"),
    "loop_period_p99_us": Label(
        "control period, 99th percentile", "µs", "one tick in a hundred took longer"
    ),
    "loop_period_max_us": Label("control period, longest", "µs", "the slowest tick"),
    "overruns": Label(
        "late control ticks", "", "ticks that took more than 1.5 × the cell's period"
    ),
}

#: The material removal (the paper's Table 7) and the polishing time.
REMOVAL: dict[str, Label] = {
    "area_mm2": Label("area mapped", "mm²"),
    "removed_volume_mm3": Label("removed volume", "mm³", "positive depths only (eq. 35)"),
    "added_volume_mm3": Label("added volume", "mm³", "where the surface is higher after"),
    "net_volume_mm3": Label("net volume", "mm³", "removed − added"),
    "removed_depth_mm": Label("removed depth", "mm", "removed volume / area"),
    "mean_depth_mm": Label("mean depth", "mm", "signed: net volume / area"),
    "max_depth_mm": Label("largest depth", "mm"),
    "time_s": Label("polishing time", "s", "the time the MRR divides by"),
    "mrr_mm3_per_s": Label("material removal rate", "mm³/s", "removed volume / polishing time"),
    "polish_time_s": Label("polishing time", "s", "time in the polish phase"),
    "time_source": Label("polishing time from"),
    "grid": Label("grid"),
}

#: The terms of the roughness table (the paper's Table 6).
STATISTICS: dict[str, Label] = {
    "mean_sd": Label("mean ± SD", "µm", "mean and sample standard deviation of the N values"),
    "n": Label("N", "", "sub-measurements per stage, paired by location and scan"),
    "d_z": Label(
        "d_z",
        "",
        "effect size of the paired test: mean of the differences / their SD "
        "(above 0.8 is a large effect)",
    ),
    "d_av": Label(
        "d_av",
        "",
        "effect size ignoring the pairing: mean difference / mean of the two stages' SDs",
    ),
    "p": Label(
        "p",
        "",
        "two-sided p of the paired t-test: chance of a difference this large "
        "if polishing changed nothing",
    ),
    "p_adj": Label(
        "p (adj.)",
        "",
        "p corrected for testing many points at once (Holm–Bonferroni); below 0.05: a real change",
    ),
    "holm_family": Label(
        "Holm family",
        "",
        "the set of tests corrected together: every test in the table (stricter), or each "
        "comparison on its own",
    ),
}

#: The force controllers (core.control.CONTROLLERS) in words.
CONTROLLERS: dict[str, Label] = {
    "polishcell": Label(
        "polishcell (default)", "", "estimates the part's stiffness as it polishes"
    ),
    "constant-relative": Label("constant impedance, relative damping", "", "the paper's eq. 15"),
    "constant-absolute": Label("constant impedance, absolute damping", "", "the paper's eq. 26"),
    "abbifc": Label("ABBIFC, as published", "", "adaptive stiffness, the paper's eq. 29"),
    "abbifc-eq26": Label("ABBIFC, eq. 26's sign", "", "adaptive stiffness, eq. 26 rearranged"),
    "adaptive": Label("adaptive damping (Duan)", "", "variable damping impedance"),
}

#: The gains of the controllers (SI, as core names them).
GAINS: dict[str, Label] = {
    "mass_kg": Label("virtual mass", "kg"),
    "damping_n_s_per_m": Label("damping", "N·s/m"),
    "stiffness_n_per_m": Label("stiffness", "N/m"),
    "ke_nominal_n_per_m": Label("nominal surface stiffness", "N/m"),
    "stiffness_max_n_per_m": Label("largest adapted stiffness", "N/m"),
    "denominator_floor_n": Label("stiffness guard", "N", "smallest force denominator allowed"),
    "sigma": Label("adaptation rate", ""),
    "epsilon_m_per_s": Label("velocity guard", "m/s"),
    "min_damping_ratio": Label("lowest damping, fraction of the damping", ""),
    "bandwidth_rad_s": Label("bandwidth", "rad/s", "how fast the force error is corrected"),
    "ke_min_n_per_m": Label("lowest surface stiffness expected", "N/m"),
    "ke_max_n_per_m": Label("highest surface stiffness expected", "N/m"),
    "ke_margin": Label("stiffness margin", "×", "the estimate is multiplied by this (≥ 1)"),
    "delay_s": Label("robot delay", "s", "command-to-motion delay the target is predicted over"),
    "surface_filter_hz": Label("surface filter", "Hz"),
    "max_rate_m_per_s": Label("largest correction speed", "m/s"),
}


#: The fields of a recipe version, in words (app.services.recipe_fields, where each field is
#: declared once with its unit and range). The hint says what the field does and which of the
#: engineer's cell limits also bounds it.
FIELDS: dict[str, Label] = {f.name: Label(f.label, f.unit, f.hint) for f in recipe_fields.FIELDS}


def field_hint(name: str) -> str:
    """What a recipe field means and its range, in words: the form's hint under the field."""
    label = FIELDS[name]
    if name not in RANGES:
        return label.hint
    return f"{label.hint}; {RANGES[name].describe()}" if label.hint else RANGES[name].describe()


def caption(name: str) -> str:
    """The caption of any name this module knows (a metric, a field, a gain, a removal
    number), else the name itself: a new name shows as it is until it is given words."""
    for table in (METRICS, REMOVAL, FIELDS, GAINS, STATISTICS):
        if name in table:
            return table[name].caption
    return name


def field_label(name: str) -> str:
    """A recipe field (or ``controller_gains.<gain>``) in words, for a message."""
    if name.startswith("controller_gains."):
        return gain_label(name.split(".", 1)[1])
    return FIELDS[name].caption if name in FIELDS else name


def gain_label(name: str) -> str:
    return GAINS[name].caption if name in GAINS else name
