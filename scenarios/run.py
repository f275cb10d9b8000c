"""Sections for a whole run: recording, the trial loop, faults and distributed agents."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from scenarios.base import Section


class Recording(Section):
    """What a run records into its bag."""

    enabled: bool = True
    bag_format: Literal["mcap", "sqlite3", "ros1"] = "mcap"
    ground_truth: bool = True
    ground_truth_hz: int = Field(48, ge=1)


class Trial(Section):
    """The hardware-in-the-loop trial: episodes of discrete steps flown by the PD controllers."""

    episodes: int = Field(1, ge=1)
    max_steps: int = Field(60, ge=1)
    settle_position_tol_m: float = Field(0.08, gt=0)
    settle_speed_tol_m_s: float = Field(0.12, gt=0)
    step_timeout_s: float = Field(8.0, gt=0)
    train_episodes: int = Field(300, ge=0)


class Faults(Section):
    """Fault injection beyond the mocap's own: a gust of wind (force on every drone, world frame)."""

    gust_start_s: float = Field(0.0, ge=0)
    gust_duration_s: float = Field(0.0, ge=0)
    gust_force_n: tuple[float, float, float] = (0.0, 0.0, 0.0)


class Agents(Section):
    """Where the learner agents run and how they talk."""

    mode: Literal["inprocess", "processes"] = "inprocess"
    transport: Literal["tcp", "ipc"] = "tcp"
    host: str = "127.0.0.1"
    base_port: int = Field(0, ge=0, le=65535)
    heartbeat_s: float = Field(0.2, gt=0)
    dead_after_s: float = Field(2.0, gt=0)
    message_delay_s: float = Field(0.0, ge=0)
    message_loss_prob: float = Field(0.0, ge=0, le=1)
    kill_agent: str | None = None
    kill_at_step: int = Field(0, ge=0)
