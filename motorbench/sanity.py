"""Design warnings of a scenario: choices that are almost certainly wrong (``defaults.design_warnings``), printed
once by ``motorbench run`` and recorded in manifest.json."""

from __future__ import annotations

from .controllers import get_controller_class
from .defaults import design_warnings
from .factory import build_context, design_parameters
from .scenario import Scenario


def scenario_warnings(scenario: Scenario) -> list[str]:
    """``defaults.design_warnings`` of a scenario: its design plant, sampling, noise and the effective horizon and
    rv of every flat MPC (after the ``auto`` preset)."""
    context = build_context(scenario)
    horizons: dict[str, int] = {}
    rvs: dict[str, float] = {}
    for spec in scenario.controllers:
        if spec.type == "flat_mpc":  # the effective params only: the controller itself was built by validation
            params = get_controller_class(spec.type).effective_params(context, spec.params_dict(), label=spec.label)
            horizons[spec.label] = int(params.horizon)
            rvs[spec.label] = float(params.rv)
    return design_warnings(design_parameters(scenario), scenario.sampling_time, scenario.n_steps,
                           speed_std=scenario.measurement_noise.speed_std, horizons=horizons, rvs=rvs)
