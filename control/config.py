"""The servo loop's configuration: every gain and threshold, with its unit."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class ServoConfig(BaseModel):
    """Gains, limits and stopping rules of the servo loop (written into every run folder)."""

    model_config = ConfigDict(extra="forbid")

    gain: float = Field(0.5, gt=0, le=1, description="fraction of v_g commanded per step")
    max_translation: float = Field(0.01, gt=0, description="largest commanded step [m]")
    max_rotation: float = Field(0.0873, gt=0, description="largest commanded step [rad] (5 deg)")
    threshold: float = Field(0.3, ge=0, le=1, description="t_g^0 of eq. (3)")
    epsilon: float = Field(0.1, ge=0, description="increase of t_g in eq. (3)")
    clear_margin: float = Field(
        0.01,
        ge=0,
        description="v_g passes unmediated while the hand's sweep to the goal, as v_g "
        "estimates it and grown by clear_scale, stays this far inside the goal's clearance "
        "from every obstacle [m]; inf: always mediate",
    )
    clear_scale: float = Field(
        1.25, ge=1, description="factor on the estimated sweep (the policy's relative error)"
    )
    # 80 ms plus ~5 ms of compute keeps commands inside the driver's 100 ms watchdog.
    stall_window: int = Field(3, ge=0, description="steps over which progress is judged; 0: off")
    stall_progress: float = Field(0.1, ge=0, lt=1, description="least relative progress expected")
    period: float = Field(0.08, gt=0, description="time given to each step [s]")
    velocity_scale: float = Field(0.5, gt=0, le=1, description="fraction of the velocity limits")
    joint_margin: float = Field(0.02, ge=0, description="distance kept from joint limits [rad]")
    fov_margin: float = Field(0.05, ge=0, lt=0.5, description="image border kept free [fraction]")
    max_iterations: int = Field(100, gt=0)
    stop_translation: float = Field(2e-5, gt=0, description="step below which to stop [m]")
    stop_rotation: float = Field(1e-4, gt=0, description="step below which to stop [rad]")
    stop_image: float = Field(2.0, gt=0, description="mean |current - goal| to stop [0-255]")
    settle_window: int = Field(
        0,
        ge=0,
        description="also stop once the image matches (stop_image) but has come no closer to "
        "the goal image in this many steps: the policy's noise floor; 0: off",
    )
    width: int = Field(128, gt=0, le=640, description="policy image width [px]")
    height: int = Field(96, gt=0, le=480, description="policy image height [px]")

    @classmethod
    def for_policy(cls, policy: str, **overrides: float) -> ServoConfig:
        """The defaults tuned for a policy, with any field overridden.

        The oracle's v_g vanishes at the goal, so its stop thresholds sit near zero. A network's
        estimate keeps a residual of its validation error there (bench/networks.py), so the
        learned policy stops once the step it asks for falls within that residual and the image
        matches the goal image.
        """
        return cls(**(POLICY_DEFAULTS.get(policy, {}) | overrides))


#: Per-policy departures from the field defaults, chosen with ``control evaluate --seed 1`` and
#: reported on ``--seed 0``. The learned policy takes steps of up to 25 mm (from a Range 1 start
#: 150 mm away a 10 mm cap alone would set the pace), commands 70 % of v_g per step, leaves v_g
#: unmediated near a clear goal (``clear_margin``) and relaxes eq. (3) by 0.15 a step, which frees
#: detours around an obstacle sooner; it settles when the image has stopped improving for 10
#: steps (``settle_window``), since a model without the fine network jitters by 0.3-0.7 mm a step
#: near the goal, above the stop thresholds. The oracle, whose stop thresholds sit near zero,
#: keeps the default step.
POLICY_DEFAULTS: dict[str, dict] = {
    "learned": {
        "gain": 0.7,
        "epsilon": 0.15,
        "max_translation": 0.025,
        "stop_translation": 3e-4,
        "stop_rotation": 3.5e-3,
        "stop_image": 12.0,
        "settle_window": 10,
    },
    # IBVS's corner features carry a depth bias of ~2 mm, which leaves the image ~4 grey
    # levels from the goal when its own error has vanished.
    "ibvs": {"stop_translation": 5e-5, "stop_rotation": 2e-4, "stop_image": 8.0},
}
