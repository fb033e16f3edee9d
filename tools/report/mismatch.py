"""Model mismatch in the report: what each estimator loses when the truth is not the host's model.

A scenario with a ``plant = { ... }`` (estimator/device_file.py) runs the emulated device on other
parameters than the host's. Its rows carry ``"plant_mismatch"`` (every key that differs: host,
plant, relative %) and, from the same scenario on the same device run once more with the host given
the truth's parameters, ``"matched_model"`` (that run's metrics) and ``"loss"`` (mismatched −
matched): what each estimator loses by not knowing the device.
"""

from __future__ import annotations

from estimator.scenario import Scenario
from tools.markdown import provenance, table

METRICS = ("mean_direction_error_deg", "max_direction_error_deg", "mean_magnitude_error_pct")
#: the model's own names for the lumped values, in the order a summary lists them
_SHORT = {"model.I_a": "I_a", "model.m": "m", "damping.c_d": "c_d", "model.arm_gravity_moment": "arm moment",
          "brake.torque_constant": "k_t", "brake.max_current": "I_max"}


def has_plant(scn: Scenario) -> bool:
    return scn.plant is not None and not scn.plant.is_empty


def summary(mismatch: dict) -> str:
    """'I_a +15 %, m +15 %, c_d −20 %' from a row's plant_mismatch (the lumped values stand for the
    bodies they are computed from); '' when matched."""
    parts = []
    for key, v in mismatch.items():
        if key.startswith("inertia.") or (key == "model.arm_gravity_moment" and "model.m" in mismatch):
            continue
        name = _SHORT.get(key, key)
        rel = v.get("relative_pct")
        if rel is None:
            parts.append(f"{name} {v['plant']}")
        else:  # whole percents for a set mismatch, three digits for an identified model's residue
            parts.append(f"{name} {rel:+.0f} %" if abs(rel) >= 0.995 else f"{name} {rel:+.2g} %")
    return ", ".join(parts)


def attach(row: dict, base: dict) -> None:
    """Add the matched run's metrics and the loss to a mismatched row."""
    row["matched_model"] = {k: base[k] for k in METRICS}
    row["loss"] = {k: row[k] - base[k] for k in METRICS}


def format_text(rows: list[dict]) -> str:
    lines = []
    for r in rows:
        if not r.get("plant_mismatch"):
            continue
        m, d = r["matched_model"], r["loss"]
        lines.append(f"S{r['scenario']} {r['estimator']:<9} plant {summary(r['plant_mismatch'])}: "
                     f"dir {r['mean_direction_error_deg']:.2f}° (matched "
                     f"{m['mean_direction_error_deg']:.2f}°, {d['mean_direction_error_deg']:+.2f}°), "
                     f"mag {r['mean_magnitude_error_pct']:.2f} % (matched "
                     f"{m['mean_magnitude_error_pct']:.2f} %, "
                     f"{d['mean_magnitude_error_pct']:+.2f})")
    return "\n".join(lines)


def markdown(rows: list[dict], argv: list[str] | None = None) -> str:
    """One line per mismatched scenario × estimator: the mismatch, the metrics, the matched model's,
    and what the mismatch costs."""
    head = ["S", "plant vs host", "estimator", "sensing", "dir ° / mag %", "matched: dir ° / mag %",
            "lost: dir ° / mag %"]
    out = []
    for r in rows:
        if not r.get("plant_mismatch"):
            continue
        m, d = r["matched_model"], r["loss"]
        sensing = "ideal" if r["encoder_bits"] is None else f"{r['encoder_bits']} bit"
        out.append([f"{r['scenario']}{' comp.' if r['compensated'] else ''}", summary(r["plant_mismatch"]),
                    r["estimator"], sensing,
                    f"{r['mean_direction_error_deg']:.2f} / {r['mean_magnitude_error_pct']:.2f}",
                    f"{m['mean_direction_error_deg']:.2f} / {m['mean_magnitude_error_pct']:.2f}",
                    f"{d['mean_direction_error_deg']:+.2f} / {d['mean_magnitude_error_pct']:+.2f}"])
    return provenance(argv) + "\n\n" + table(head, out)
