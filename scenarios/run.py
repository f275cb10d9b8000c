"""Sections for a whole run: recording, the trial loop, faults and distributed agents."""

from __future__ import annotations

from typing import Literal

from pydantic import AwareDatetime, Field, model_validator

from scenarios.base import Section


class Recording(Section):
    """What a run records into its bag, and how.

    ``writer`` ``process`` writes the bag in a separate writer process (as a lab records with
    ``rosbag record``; ``mocap.bags.writer_process``): the run only packs each message's bytes and
    hands them over in batches. ``inline`` writes it in the run's own process.
    """

    enabled: bool = True
    bag_format: Literal["mcap", "sqlite3", "ros1"] = "mcap"
    writer: Literal["process", "inline"] = "process"
    ground_truth: bool = True
    ground_truth_hz: int = Field(48, ge=1)
    # The bags' clock: every stamp is this epoch time plus the run's time; unset, the run's
    # wall-clock start (set it for bags that repeat byte for byte).
    start_time: AwareDatetime | None = None


class Trial(Section):
    """The hardware-in-the-loop trial: episodes of discrete steps flown by the PD controllers.

    A step ends when every drone's estimate is within ``settle_position_tol_m`` of its
    waypoint and slower than ``settle_speed_tol_m_s``, or after ``step_timeout_s``. Without a
    policy the trial first trains ``train_episodes`` episodes on the discrete game: 1000
    give a greedy success rate of 0.97 on ``lab_2drone`` (300 give 0.85; measured with
    ``learner.train.evaluate_greedy``, 300 starts, 60 steps). ``learn_online`` updates the
    policy from the flown steps (the paper's lab run learns while flying); while learning,
    the team explores (Algorithm 1's random joint action) with probability at least
    ``explore_epsilon``, which also breaks the rare loops of a greedy policy (1 to 5 % of
    starts after 1000 training episodes). ``--no-learn`` flies greedily (epsilon 0), and so
    does ``--greedy`` while still learning. A step is scored once every drone has stayed
    within the settle tolerances for ``dwell_s``.
    """

    episodes: int = Field(3, ge=1)
    max_steps: int = Field(60, ge=1)
    settle_position_tol_m: float = Field(0.08, gt=0)
    settle_speed_tol_m_s: float = Field(0.12, gt=0)
    step_timeout_s: float = Field(8.0, gt=0)
    # A step is scored once every drone has stayed within the settle tolerances this long
    # (a lab reads its cameras on a hovering team), at most step_timeout_s after settling.
    dwell_s: float = Field(1.0, ge=0)
    train_episodes: int = Field(1000, ge=0)
    learn_online: bool = True
    explore_epsilon: float = Field(0.1, ge=0, le=1)
    # The moving reference each move follows (testbed.trial.flight.FlightLoop.fly): slow
    # enough that the PD lag stays a few centimetres off the planned straight path.
    reference_speed_xy_m_s: float = Field(0.5, gt=0)
    reference_speed_z_m_s: float = Field(0.4, gt=0)
    # The reference accelerates and brakes at these (a trapezoidal speed profile,
    # testbed.trial.reference); g tan(12 deg) = 2.1 m/s^2 is the indoor firmware's limit.
    reference_accel_xy_m_s2: float = Field(1.0, gt=0)
    reference_accel_z_m_s2: float = Field(0.5, gt=0)
    # Safety of drones flown through ROS (testbed.ros.safety; `trial --plant ros`): an
    # airborne drone without a mocap pose for mocap_silence_s hovers silence_hover_s, then
    # lands; one below battery_land_percent lands; one still landed takeoff_answer_s after a
    # take-off request aborts the trial.
    mocap_silence_s: float = Field(0.5, gt=0)
    silence_hover_s: float = Field(1.0, ge=0)
    battery_land_percent: float = Field(15.0, ge=0, le=100)
    takeoff_answer_s: float = Field(3.0, gt=0)


class Faults(Section):
    """Fault injection beyond the mocap's own: a gust of wind (force on every drone, world frame)."""

    gust_start_s: float = Field(0.0, ge=0)
    gust_duration_s: float = Field(0.0, ge=0)
    gust_force_n: tuple[float, float, float] = (0.0, 0.0, 0.0)


class Agents(Section):
    """Where the learner agents run and how they talk.

    ``mode`` ``processes`` runs each UAV's agent in its own OS process, talking over ZeroMQ
    (``transport`` tcp on ``host``, or ipc). The driver (the learn or trial loop) binds
    ``base_port`` and agent i (team order) ``base_port + 1 + i``; 0 = ephemeral ports, learnt
    at start-up. ``addresses`` fixes the address of any agent (or ``driver``), as
    ``"NAME=ADDRESS"`` entries, e.g. ``"ardrone2=tcp://10.0.0.5:5601"`` for an agent on
    another host; agents named in ``external`` are not started by the driver but by hand
    (``python -m learner.agent_process NAME --driver ADDRESS``). Heartbeats every
    ``heartbeat_s``; an agent silent for ``dead_after_s`` is dead and ends the run as failed.
    An agent waits at most ``round_timeout_s`` for its peers' messages of one decision round,
    then the round falls back to every UAV staying; meanwhile it asks a silent peer again every
    ``resend_after_s`` (0 = never), so a lost message costs a repeat, not the round. Faults:
    ``message_delay_s`` and ``message_loss_prob`` on every agent-to-agent message (whether an
    attempt is lost is a function of the seed and the message alone, so faulted runs repeat:
    :func:`learner.transport_zmq.loss_draw`); ``kill_agent`` is killed (SIGKILL) before
    decision round ``kill_at_step``.
    """

    mode: Literal["inprocess", "processes"] = "inprocess"
    transport: Literal["tcp", "ipc"] = "tcp"
    host: str = "127.0.0.1"
    base_port: int = Field(0, ge=0, le=65535)
    addresses: tuple[str, ...] = ()
    external: tuple[str, ...] = ()
    heartbeat_s: float = Field(0.2, gt=0)
    dead_after_s: float = Field(2.0, gt=0)
    round_timeout_s: float = Field(1.0, gt=0)
    resend_after_s: float = Field(0.05, ge=0)
    startup_timeout_s: float = Field(30.0, gt=0)
    message_delay_s: float = Field(0.0, ge=0)
    message_loss_prob: float = Field(0.0, ge=0, le=1)
    kill_agent: str | None = None
    kill_at_step: int = Field(0, ge=0)

    @model_validator(mode="after")
    def _liveness(self) -> Agents:
        if self.dead_after_s <= 2 * self.heartbeat_s:
            raise ValueError(
                f"dead_after_s {self.dead_after_s} s must exceed two heartbeats "
                f"(2 x heartbeat_s = {2 * self.heartbeat_s} s)"
            )
        for entry in self.addresses:
            name, sep, address = entry.partition("=")
            if not sep or not name or not address.startswith(("tcp://", "ipc://")):
                raise ValueError(
                    f"addresses: expected NAME=tcp://HOST:PORT or NAME=ipc://PATH, got {entry!r}"
                )
        return self

    def address_map(self) -> dict[str, str]:
        """``addresses`` as ``{name: address}``."""
        return dict(e.split("=", 1) for e in self.addresses)


# The topic kinds a ``[ros]`` section (and a topic-map file) may name, as the lab's drivers do.
ROS_TOPIC_KINDS = ("pose", "cmd_vel", "takeoff", "land", "reset", "navdata", "imu", "odometry")


class Ros(Section):
    """The lab's ROS graph: topic names, namespaces and body names, as the lab's launch files have them.

    The same keys as the topic-map file ``testbed replay --topics`` reads: a topic pattern per
    kind with ``{body}`` for the body name (unset: the drivers' defaults,
    ``/vrpn_client_node/{body}/pose`` of vrpn_client_ros and ``/{body}/cmd_vel``,
    ``/{body}/ardrone/...`` of ardrone_autonomy), and ``bodies`` mapping a ROS body name
    (mocap rigid body and drone namespace) to a UAV name. ``root_namespace`` serves or flies a
    single drone in ardrone_autonomy's root namespace (``/cmd_vel``, ``/ardrone/...``).
    ``testbed serve`` and ``testbed trial --plant ros`` use them; ``--topics MAP.toml`` overrides.
    """

    pose: str | None = None
    cmd_vel: str | None = None
    takeoff: str | None = None
    land: str | None = None
    reset: str | None = None
    navdata: str | None = None
    imu: str | None = None
    odometry: str | None = None
    bodies: dict[str, str] = Field(default_factory=dict)
    root_namespace: bool = False

    @model_validator(mode="after")
    def _patterns(self) -> Ros:
        for key in ROS_TOPIC_KINDS:
            value = getattr(self, key)
            if value is not None and (not value.startswith("/") or "{body}" not in value):
                raise ValueError(
                    f"{key} = {value!r}: expected a topic pattern starting with '/' and "
                    "holding {body}"
                )
        return self

    def patterns(self) -> dict[str, str]:
        """The topic patterns this section sets (kind -> pattern)."""
        return {k: v for k in ROS_TOPIC_KINDS if (v := getattr(self, k)) is not None}
