"""The driver factory: every command names a driver with a `DriverSpec` and gets it built by `make_driver`.

The names a user can type are registered here too (the presets' aggressiveness is the style's:
`drivers/style.py`). `collect`, `demo`, `drive`, `eval` and `bench` build their drivers through this
module only, so a driver is set up the same way whichever command drives it (a DAgger expert's
calibration, a scripted driver's action noise, a human driver's window and its one-line errors).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from stage_sumo.drivers.recovery import ActionNoiseConfig, TakeoverConfig
from stage_sumo.drivers.style import PRESET_AGGRESSIVENESS
from stage_sumo.errors import UserError

MIXED_DRIVER = "mixed"
"""The scripted driver whose aggressiveness is drawn uniformly in [0, 1] per episode (from its seed)."""
SCRIPTED_DRIVERS = (*PRESET_AGGRESSIVENESS, MIXED_DRIVER)
"""The scripted drivers a user can name: the presets and `mixed`."""
SCRIPTED_AT = "scripted"
"""A scripted driver at a given `aggressiveness` (eval's aggressiveness levels; not typed by users)."""
LANE_KEEPING_DRIVER = "lane_keeping"
"""Follows its lane at a steady speed, nothing else (demo, the env benchmark)."""
HUMAN_DRIVERS = ("keyboard", "wheel")
"""A person in a pygame window."""
POLICY_DRIVER = "policy"
"""The trained STAGE policy (a checkpoint, default the bundled model)."""
EXPERTS = (MIXED_DRIVER, *PRESET_AGGRESSIVENESS)
"""The shadow experts of `collect --driver policy`: `mixed` takes its aggressiveness from the episode's style."""


@dataclass(frozen=True)
class DriverSpec:
    """A driver as a command names it. Only the fields of the named kind are read.

    Scripted (a preset, `mixed`, `scripted`) and `lane_keeping`:
        aggressiveness: overrides the preset's (required for `scripted`; None with `mixed`: drawn per episode).
        noise: DART noise on the executed controls (labels stay clean); off by default.
    `policy`:
        checkpoint: the checkpoint to load (None: the bundled model), unless `make_driver` is handed a policy.
        style, execute, show_extremes: as `PolicyDriver` (the starting style; controls or trajectory; the
            plans at style -1 and +1 for the window).
        shield: the give-way and lane-change shield around the policy's actions (`drivers.shield`); off by default.
        expert: None, the policy drives alone; a name of `EXPERTS`, a scripted expert runs in its shadow,
            labels every state and takes over beyond `takeover` (DAgger); `aggressiveness` then fixes the
            expert's instead of the preset's.
    `keyboard`, `wheel`:
        realtime_factor: 1 = real time, 0 = no waiting; window_title: the window's caption;
        wheel_profile (None: the bundled Logitech G923 profile) and joystick_index: the wheel's.
    """

    name: str
    aggressiveness: float | None = None
    noise: ActionNoiseConfig = field(default_factory=ActionNoiseConfig)
    checkpoint: str | Path | None = None
    style: float = 0.0
    execute: str = "controls"
    show_extremes: bool = False
    shield: bool = False
    expert: str | None = None
    takeover: TakeoverConfig = field(default_factory=TakeoverConfig)
    realtime_factor: float = 1.0
    window_title: str = "stage-sumo"
    wheel_profile: Path | None = None
    joystick_index: int = 0

    @property
    def human(self) -> bool:
        return self.name in HUMAN_DRIVERS

    @property
    def fixed_aggressiveness(self) -> float | None:
        """The aggressiveness every episode drives (or, with a shadow expert, is labelled) with: the override,
        else the preset's; None where it is drawn per episode (`mixed`) or there is none (a person, a
        policy alone, lane keeping)."""
        scripted = self.expert if self.name == POLICY_DRIVER else self.name
        if scripted == SCRIPTED_AT:
            return self.aggressiveness
        if scripted not in PRESET_AGGRESSIVENESS:
            return None
        return self.aggressiveness if self.aggressiveness is not None else PRESET_AGGRESSIVENESS[scripted]


def check_driver_name(name: str, allowed: tuple[str, ...]) -> str:
    """`name` if it is one of `allowed`, else the one-line error every command gives."""
    if name not in allowed:
        raise UserError(f"unknown driver '{name}' (choose one of: {', '.join(allowed)})")
    return name


def make_driver(spec: DriverSpec, policy=None):
    """The driver `spec` names, ready for `reset`. `policy`: an already loaded Policy for a `policy` spec
    (eval's workers keep one per checkpoint); otherwise `spec.checkpoint` is loaded, with a one-line error."""
    if spec.name in SCRIPTED_DRIVERS or spec.name == SCRIPTED_AT:
        return _scripted(spec)
    if spec.name == LANE_KEEPING_DRIVER:
        from stage_sumo.drivers.lane_keeping import LaneKeepingDriver

        return LaneKeepingDriver()
    if spec.name == POLICY_DRIVER:
        return _policy(spec, policy)
    if spec.human:
        return _human(spec)
    raise UserError(f"unknown driver '{spec.name}' (choose one of: "
                    f"{', '.join((*SCRIPTED_DRIVERS, LANE_KEEPING_DRIVER, *HUMAN_DRIVERS, POLICY_DRIVER))})")


def _scripted(spec: DriverSpec):
    from stage_sumo.drivers.recovery import NoisyDriver
    from stage_sumo.drivers.scripted import ScriptedDriver

    if spec.name == SCRIPTED_AT and spec.aggressiveness is None:
        raise UserError(f"driver '{SCRIPTED_AT}' needs an aggressiveness in [0, 1]")
    driver = ScriptedDriver(spec.name, aggressiveness=spec.aggressiveness)
    return NoisyDriver(driver, spec.noise) if spec.noise.active else driver


def _policy(spec: DriverSpec, policy):
    from stage_sumo.drivers.policy import PolicyDriver

    if policy is None:
        from stage_sumo.checkpoints import load_policy_or_fail

        policy = load_policy_or_fail(spec.checkpoint)
    if spec.expert is None:
        from stage_sumo.drivers.shield import Shield

        return PolicyDriver(policy, style=spec.style, execute=spec.execute, show_extremes=spec.show_extremes,
                            shield=Shield() if spec.shield else None)
    from stage_sumo.drivers.recovery import ShadowExpertDriver
    from stage_sumo.drivers.scripted import ScriptedDriver

    check_driver_name(spec.expert, EXPERTS)
    # The expert's aggressiveness follows the policy's style through the policy's own calibration.
    percentiles = tuple(policy.style_calibration.get("percentiles", (5.0, 95.0)))
    return ShadowExpertDriver(PolicyDriver(policy), lambda a: ScriptedDriver("normal", aggressiveness=a),
                              takeover=spec.takeover, calibration_percentiles=percentiles,
                              fixed_aggressiveness=spec.fixed_aggressiveness)


def _human(spec: DriverSpec):
    """The keyboard or wheel driver with its window; every way it can fail is a one-line UserError."""
    from stage_sumo.ui.display import display_available

    if not display_available():
        raise UserError(f"the {spec.name} driver needs a window but there is no display (DISPLAY/WAYLAND_DISPLAY "
                        "unset): run it on a desktop session (tests: SDL_VIDEODRIVER=dummy)")
    from stage_sumo.ui.human_window import HumanWindow

    if spec.name == "wheel":
        from stage_sumo.drivers.wheel import WheelDriver, load_profile, open_joystick

        profile = load_profile(spec.wheel_profile)
        joystick = open_joystick(spec.joystick_index, profile)
        return WheelDriver(HumanWindow(realtime_factor=spec.realtime_factor, title=spec.window_title),
                           profile, joystick=joystick)
    from stage_sumo.drivers.keyboard import KeyboardDriver

    return KeyboardDriver(HumanWindow(realtime_factor=spec.realtime_factor, title=spec.window_title))
