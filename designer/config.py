"""The muscle configuration (``muscle.toml``): schema, defaults and validation.

Every number the paper fixes by hand is a field here, and every physical field carries its unit
in its name (``mass_kg``, ``k1_N_per_m``).  The built-in default is the paper's numerical
example (``designer/defaults/paper.toml``).  Errors name the field, say what is wrong and how
to fix it; they are raised as :class:`~designer.exceptions.ConfigError`.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from designer.exceptions import ConfigError

__all__ = [
    "BUILTIN_CONFIGS",
    "DEFAULT_CONFIG",
    "ActuatorConfig",
    "Config",
    "DesignConfig",
    "FirmwareConfig",
    "NetworkConfig",
    "PerformanceConfig",
    "PeriodsConfig",
    "SimulationConfig",
    "ThermalConfig",
    "builtin_config_text",
    "default_config_text",
    "load_config",
    "parse_config",
]

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
EndCondition = Literal["fixed", "free"]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


class NetworkConfig(_Section):
    """Topology and mechanics: ``fibres`` chains in parallel of ``esas_per_fibre`` ESAs each.

    Each ESA is two coil masses joined by (k1, c1); consecutive ESAs of a fibre, and the end
    masses of a fibre to the frame when that end is ``fixed``, are joined by (k2, c2).
    """

    fibres: int = Field(1, ge=1, le=16)
    esas_per_fibre: int = Field(8, ge=1, le=64)
    ends: tuple[EndCondition, EndCondition] = ("fixed", "fixed")
    mass_kg: Positive = 2.94e-3
    k1_N_per_m: Positive = 0.343
    c1_Ns_per_m: NonNegative = 1.75e-16
    k2_N_per_m: Positive = 0.343
    c2_Ns_per_m: NonNegative = 1.75e-16
    force_pattern: Literal["paper", "antagonistic"] = "paper"

    @property
    def n_esa(self) -> int:
        return self.fibres * self.esas_per_fibre


class ActuatorConfig(_Section):
    """The force-voltage map F = force_per_volt * V + force_offset and the supply."""

    force_per_volt_N_per_V: Positive = 0.0146
    force_offset_N: float = -0.0088
    supply_voltage_V: Positive = 12.0
    compensate_offset: bool = True

    @property
    def max_force_N(self) -> float:
        """Largest force magnitude one ESA can produce in both directions.

        Over V in [-supply, +supply] the map gives F in [offset - g Vs, offset + g Vs]; the
        range symmetric about zero, which a controller may command either way, is
        g Vs - |offset|.
        """
        return self.force_per_volt_N_per_V * self.supply_voltage_V - abs(self.force_offset_N)

    @model_validator(mode="after")
    def _has_force_range(self) -> ActuatorConfig:
        if self.max_force_N <= 0:
            raise ValueError(
                f"force_offset_N ({self.force_offset_N}) is at least the largest force the supply "
                f"gives ({self.force_per_volt_N_per_V} N/V x {self.supply_voltage_V} V), so an ESA "
                "has no force range; raise supply_voltage_V or correct the force-voltage map"
            )
        return self


class PerformanceConfig(_Section):
    """Performance output p = C x + D u, the disturbance bound and the input bounds."""

    position_weight: Positive = 0.1
    velocity_weight: NonNegative = 0.0
    input_weight: NonNegative = 0.01
    output_form: Literal["paper", "stacked"] = "paper"
    rho: Positive = 2.8284
    u_max_N: Positive = 250.0
    per_actuator_limit: bool = False
    disturbance_model: Literal["actuator", "external"] = "actuator"
    x0: Literal["zero"] = "zero"


class DesignConfig(_Section):
    """How the designer searches: method, alpha, actuator weight, target, tolerances."""

    method: Literal["A", "B", "C"] = "C"
    alpha: Positive | None = None
    alpha_min: Positive = 1e-3
    alpha_max: Positive = 0.169
    alpha_points: int = Field(12, ge=2, le=200)
    actuator_weight: NonNegative = 0.0
    target_mu2: Positive | None = 0.4
    p_min_eig: Positive = 1e-7
    solver: Literal["auto", "CVXOPT", "CLARABEL", "SCS"] = "auto"
    workers: int | None = Field(None, ge=1)
    scheduler: str | None = None
    sca_max_iter: int = Field(50, ge=1, le=1000)
    sca_tol: Positive = 1e-2

    @model_validator(mode="after")
    def _alpha_range(self) -> DesignConfig:
        if self.alpha_min >= self.alpha_max:
            raise ValueError(
                f"alpha_min ({self.alpha_min}) must be smaller than alpha_max ({self.alpha_max}); "
                "set alpha_min < alpha_max, or set `alpha` to design at one fixed value"
            )
        return self


class SimulationConfig(_Section):
    """The verification scenario: d(t) = amplitude * cos(omega t) on every channel."""

    t_end_s: Positive = 60.0
    disturbance_amplitude_N: NonNegative = 1.0
    disturbance_omega_rad_s: NonNegative = 0.1
    samples: int = Field(3001, ge=11, le=1_000_000)
    # the sampled loop's simulated mu may exceed the certified continuous mu by this fraction
    sampled_mu_tolerance: NonNegative = 0.05


class ThermalConfig(_Section):
    """First-order thermal model of one ESA's coils, C dT/dt = R I^2 - (T - T_amb)/R_th.

    The heat is the Joule loss of the current the design actually drives: the firmware's
    voltage V = (|u| - force_offset)/force_per_volt (clipped at the supply) across the coil
    resistance.  Defaults: two coils of 100 turns of AWG 34 (about 2.7 ohm each, in series),
    a silicone body of a few grams, and a limit fit for a device worn on the skin.
    """

    coil_resistance_ohm: Positive = 5.4
    thermal_resistance_K_per_W: Positive = 20.0
    thermal_capacitance_J_per_K: Positive = 3.0
    ambient_C: float = 25.0
    limit_C: float = 80.0

    @model_validator(mode="after")
    def _limit_above_ambient(self) -> ThermalConfig:
        if self.limit_C <= self.ambient_C:
            raise ValueError(
                f"limit_C ({self.limit_C}) must be above ambient_C ({self.ambient_C}); "
                "raise the limit or lower the ambient temperature"
            )
        return self


class PeriodsConfig(_Section):
    """Time periods of the actuator rotation and their logistic constraints.

    ESAs are numbered from 1.  ``forced_off``/``forced_on`` hold one list per period (shorter
    lists mean no constraint for the remaining periods); ``damaged`` ESAs are off in every
    period.  ``max_consecutive_on`` and ``min_rest`` count periods of the cyclic schedule.
    """

    count: int = Field(1, ge=1, le=32)
    length_s: Positive = 60.0
    forced_off: list[list[int]] = Field(default_factory=list)
    forced_on: list[list[int]] = Field(default_factory=list)
    min_active: int = Field(1, ge=1)
    max_active: int | None = Field(None, ge=1)
    damaged: list[int] = Field(default_factory=list)
    max_consecutive_on: int | None = Field(None, ge=1)
    min_rest: int = Field(0, ge=0)
    thermal: ThermalConfig | None = None
    switching_margin: float = Field(50.0, ge=1.0)
    switch_transition_s: Positive = 0.01

    @model_validator(mode="after")
    def _shapes(self) -> PeriodsConfig:
        for name in ("forced_off", "forced_on"):
            lists = getattr(self, name)
            if len(lists) > self.count:
                raise ValueError(
                    f"{name} has {len(lists)} lists but there are {self.count} periods; "
                    "give at most one list per period"
                )
        if self.max_active is not None and self.max_active < self.min_active:
            raise ValueError(
                f"max_active ({self.max_active}) is below min_active ({self.min_active}); "
                "make max_active >= min_active"
            )
        return self


class AdcConfig(_Section):
    """Position sensors: ADC counts = zero_count + x / metres_per_count, 10 bit."""

    zero_count: float = Field(511.5, ge=0, le=1023)
    metres_per_count: Positive = 4e-5
    valid_min_count: int = Field(8, ge=0, le=1023)
    valid_max_count: int = Field(1015, ge=0, le=1023)
    # a still sensor's noise, RMS counts (designer/noise.py); the default is the 10-bit
    # quantisation alone, 1/sqrt(12): enter the sensors' measured value
    noise_counts_rms: Positive = 0.2886751345948129


class FirmwareConfig(_Section):
    """What the generated firmware runs at, and where everything is wired."""

    control_rate_hz: int = Field(500, ge=50, le=2000)
    pwm_frequency_hz: int = Field(20000, ge=15000, le=100000)
    baud: int = Field(1_000_000, ge=9600)
    number_format: Literal["fixed", "float"] = "fixed"
    # fixed point's gain word (firmware/quantise.py): "auto" keeps 16 bits while the control
    # step fits its budget and takes 8 (certified as quantised) when it does not
    gain_bits: Literal["auto", 8, 16] = "auto"
    telemetry_decimation: int = Field(5, ge=1, le=255)
    heartbeat_timeout_ms: int = Field(0, ge=0, le=60000)
    estimator: Literal["alpha_beta"] = "alpha_beta"
    estimator_bandwidth_hz: Positive = 40.0
    pwm_pins: list[int] = Field(default_factory=lambda: [5, 2, 3, 6, 7, 8, 46, 45])
    dir_pins: list[int] = Field(default_factory=lambda: [22, 23, 24, 25, 26, 27, 28, 29])
    enable_pin: int | None = 30
    adc_channels: list[int] = Field(default_factory=lambda: list(range(16)))
    adc: AdcConfig = AdcConfig()
    can: bool = False


class Config(_Section):
    """A whole ``muscle.toml``."""

    schema_version: Literal[1] = 1
    name: str = "exomuscle"
    network: NetworkConfig = NetworkConfig()
    actuator: ActuatorConfig = ActuatorConfig()
    performance: PerformanceConfig = PerformanceConfig()
    design: DesignConfig = DesignConfig()
    simulation: SimulationConfig = SimulationConfig()
    periods: PeriodsConfig = PeriodsConfig()
    firmware: FirmwareConfig = FirmwareConfig()

    @model_validator(mode="after")
    def _cross_checks(self) -> Config:
        n = self.network.n_esa
        for i in self.periods.damaged:
            if not 1 <= i <= n:
                raise ValueError(
                    f"periods.damaged lists ESA {i}, but the network has ESAs 1..{n}; "
                    "number ESAs from 1"
                )
        for name in ("forced_off", "forced_on"):
            for j, period in enumerate(getattr(self.periods, name)):
                for i in period:
                    if not 1 <= i <= n:
                        raise ValueError(
                            f"periods.{name}[{j}] lists ESA {i}, but the network has ESAs "
                            f"1..{n}; number ESAs from 1"
                        )
        if self.periods.max_active is not None and self.periods.max_active > n:
            raise ValueError(
                f"periods.max_active ({self.periods.max_active}) exceeds the {n} ESAs of the "
                "network; lower it"
            )
        return self


# Built-in configs by name: `exo design paper-2x4`, `exo config --show paper-2x4`.
BUILTIN_CONFIGS: dict[str, str] = {
    "paper": "defaults/paper.toml",
    "paper-2x4": "defaults/paper_2x4.toml",
    "rotation": "defaults/rotation.toml",
}
DEFAULT_CONFIG = "paper"


def builtin_config_text(name: str) -> str:
    """The TOML text of a built-in config (see :data:`BUILTIN_CONFIGS`)."""
    if name not in BUILTIN_CONFIGS:
        raise ConfigError(
            f"{name!r} is neither a config file nor a built-in config; built-in configs are "
            f"{', '.join(BUILTIN_CONFIGS)}; or give the path of a muscle.toml"
        )
    return resources.files("designer").joinpath(BUILTIN_CONFIGS[name]).read_text()


def default_config_text() -> str:
    """The text of the built-in default, the paper's numerical example."""
    return builtin_config_text(DEFAULT_CONFIG)


def _field_path(loc: tuple[Any, ...]) -> str:
    parts = [str(p) for p in loc if not str(p).startswith("function-")]
    return ".".join(parts) if parts else "(top level)"


def _hint(kind: str, path: str) -> str:
    hints = {
        "extra_forbidden": "remove it, or check its spelling against `exo config --show`",
        "missing": "add it",
        "greater_than": "give a positive value",
        "greater_than_equal": "give a larger value",
        "less_than_equal": "give a smaller value",
        "literal_error": "use one of the values listed",
    }
    return hints.get(kind, "see `exo config --show` for the expected form")


def parse_config(text: str, source: str = "muscle.toml") -> Config:
    """Parse and validate TOML text; raise :class:`ConfigError` naming the bad field."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(
            f"{source}: not valid TOML: {exc}. Fix the syntax at that line."
        ) from None
    try:
        return Config.model_validate(raw)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            path = _field_path(err["loc"])
            got = err.get("input")
            got_txt = "" if isinstance(got, dict) or err["type"] == "missing" else f" (got {got!r})"
            msg = err["msg"].removeprefix("Value error, ")
            lines.append(f"{source}: {path}: {msg}{got_txt}; {_hint(err['type'], path)}")
        raise ConfigError("\n".join(lines)) from None


def load_config(path: str | Path | None = None) -> tuple[Config, str]:
    """Load a config file, a built-in config by name, or the built-in default when None.

    A name of :data:`BUILTIN_CONFIGS` (``paper``, ``paper-2x4``) selects a built-in config
    unless a file of that name exists.  Returns the validated config and the text it was
    read from (kept in design.json).
    """
    if path is None:
        text = default_config_text()
        return parse_config(text, "built-in paper example"), text
    p = Path(path)
    if str(path) in BUILTIN_CONFIGS and not p.exists():
        text = builtin_config_text(str(path))
        return parse_config(text, f"built-in config {path}"), text
    if not p.is_file():
        raise ConfigError(
            f"{p}: no such config file; give the path of a muscle.toml, a built-in name "
            f"({', '.join(BUILTIN_CONFIGS)}), or nothing for the built-in paper example"
        )
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read it as text ({exc}); give a UTF-8 TOML file") from None
    return parse_config(text, str(p)), text
