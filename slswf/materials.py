"""Material presets. Every value carries its source tag (see shared/reference/literature.md):
[C] read in the cited source, [K] standard literature value, [D] derived, [A] an assumption of
ours where the literature gives no single number (overridable in the scene)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Sourced:
    value: float
    source: str


PRESETS: dict[str, dict[str, Sourced]] = {
    "PA12": {
        "density": Sourced(1010.0, "[K] bulk PA12, Evonik/EOS datasheets"),
        "specific_heat": Sourced(
            1700.0,
            "[A] between 1.2 kJ/(kg K) at 25 C and 2.0-2.4 kJ/(kg K) near 150-170 C [K]; "
            "the seed paper states none",
        ),
        "conductivity": Sourced(0.28, "[C] solid PA12, Yuan et al. 2013 via HSSSimulations.jl; seed paper Table 1"),
        "absorptivity": Sourced(0.9, "[K] PA12 at 10.6 um, 0.9-0.95"),
        "emissivity": Sourced(0.92, "[C] pyrometer calibration, PA2200"),
        "sintering_temperature": Sourced(456.15, "[K] 183 C, inside the DSC melting peak 176-187 C"),
        "contact_radius_ratio": Sourced(
            0.4,
            "[D] mean contact radius / particle radius chosen so that a poured bed "
            "(packing ~0.58, ~5.5 contacts) has the mean-field conductivity phi Z H/(2 pi R) "
            "~0.12 W/(m K) of loose PA12 powder at 170 C [C]; it lumps gas-gap conduction",
        ),
    }
}


def preset(name: str) -> dict[str, float]:
    return {k: v.value for k, v in PRESETS[name].items()}
