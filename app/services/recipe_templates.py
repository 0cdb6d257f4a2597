"""Named starting points for a new recipe: every field filled with a value that validates on
the default cell limits, so that an engineer changes what differs instead of typing 13
numbers.

The process values are the paper's where it gives them (Wahballa et al. 2025, section 5:
F_d = 10 N, P240 abrasive, 4.0 bar, K_e ≈ 5000 N/m, v_max 110 mm/s on the curved path and
70 mm/s on the complex one; section 4: F_d = 50 N, v_max 73.2 mm/s with 1.8 s ramps); the
rest are polishcell's defaults (each field's ``start`` in app.services.recipe_fields): its
own controller with its default gains, a 5 mm/s approach, 2 N to detect contact, a 1 s force
ramp, 20 mm retract, 6000 rpm. The recipes page
embeds them (``/recipes``: "Start from"); ``tests/app/test_recipe_templates.py`` validates
each one through the API.
"""

from __future__ import annotations

from typing import Any

from app.services.recipe_fields import FIELDS

__all__ = ["TEMPLATES"]

#: What every template shares: each field's starting value (app.services.recipe_fields).
_COMMON: dict[str, Any] = {f.name: f.start for f in FIELDS if f.start is not ...}

#: ``{key, name, description, version}``; ``version`` is a whole VersionCreate body.
TEMPLATES: tuple[dict[str, Any], ...] = (
    {
        "key": "finish-10n-50",
        "name": "Finish pass, 10 N, 50 mm/s",
        "description": "P240 at 4 bar on a part of about 5000 N/m: the paper's process, slower",
        "version": {
            **_COMMON,
            "force_n": 10.0,
            "v_max_mm_per_s": 50.0,
            "t_acc_s": 1.0,
            "t_dec_s": 1.0,
            "notes": "finish pass, P240",
        },
    },
    {
        "key": "paper-curved-10n-110",
        "name": "Paper's experiment, curved path: 10 N, 110 mm/s",
        "description": "section 5 of the paper: P240, 4 bar, v_max 110 mm/s",
        "version": {
            **_COMMON,
            "force_n": 10.0,
            "v_max_mm_per_s": 110.0,
            "t_acc_s": 1.0,
            "t_dec_s": 1.0,
            "notes": "the paper's curved path (Table 1)",
        },
    },
    {
        "key": "paper-complex-10n-70",
        "name": "Paper's experiment, complex path: 10 N, 70 mm/s",
        "description": "section 5 of the paper: P240, 4 bar, v_max 70 mm/s",
        "version": {
            **_COMMON,
            "force_n": 10.0,
            "v_max_mm_per_s": 70.0,
            "t_acc_s": 1.0,
            "t_dec_s": 1.0,
            "notes": "the paper's complex and curved-complex paths (Tables 2, 3)",
        },
    },
    {
        "key": "heavy-50n-73",
        "name": "Heavy pass, 50 N, 73 mm/s",
        "description": "the paper's simulations (section 4): 50 N, 1.8 s ramps",
        "version": {
            **_COMMON,
            "force_n": 50.0,
            "v_max_mm_per_s": 73.2,
            "t_acc_s": 1.8,
            "t_dec_s": 1.8,
            "contact_threshold_n": 5.0,
            "force_ramp_s": 2.0,
            "notes": "heavy pass at the paper's simulated force",
        },
    },
)
