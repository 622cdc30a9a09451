"""The runtime takes the drivers' readings into its channel windows also while it looks at no
window: during a pause at a posture boundary the readings waiting in its queues stay bounded
(they were taken only at setpoints, polls and acquisitions, and piled up at the rigs' rate, about
1,600 a second on the demo rig, for as long as a pause lasted)."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

import daq.runtime as runtime_mod
from daq.boundary import CommandFaultError
from daq.campaign import load_campaign
from daq.campaign_run import execute
from daq.overrides import parse_override
from daq.recorded_run import plan_of
from daq.rig_runtime import run_loop
from daq.run_control import RunControl

ROOT = Path(__file__).resolve().parent.parent
PAUSE_S = 4.0  # s of clock time, looked at every second


def test_readings_do_not_pile_up_while_a_run_is_paused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sets = ("postures.count=3", "postures.strategy=random", "identify.enabled=false")
    campaign = load_campaign(ROOT / "examples" / "campaign.toml", [parse_override(s) for s in sets])
    plan = plan_of(campaign)
    started: list[runtime_mod.CampaignRuntime] = []
    start = runtime_mod.CampaignRuntime.start

    async def keep(self: runtime_mod.CampaignRuntime) -> None:
        await start(self)
        started.append(self)

    monkeypatch.setattr(runtime_mod.CampaignRuntime, "start", keep)
    queued: list[int] = []
    paused: list[bool] = []
    control = RunControl()

    class PauseAfterFirst:
        def on_event(self, row: object) -> None:
            pass

        def on_posture(self, row: object, progress: object) -> None:
            if not paused:
                paused.append(True)
                control.pause()
                asyncio.get_running_loop().create_task(watch())

    async def watch() -> None:
        rt = started[0]
        for _ in range(int(PAUSE_S)):
            await rt.clock.sleep(1.0)
            queued.append(sum(q.qsize() for _, q in rt._queues))
        control.abort("paused long enough")

    async def main() -> None:
        with pytest.raises(CommandFaultError):
            await execute(
                campaign, plan, tmp_path / "run.h5", control=control, observers=[PauseAfterFirst()]
            )

    run_loop(campaign.rig, main())
    assert len(queued) == int(PAUSE_S)
    # at most 0.2 s of the rig's readings wait at any look (the drain runs every 0.05 s); a
    # queue taken only at setpoints would hold about 1,600 per second of the pause
    assert max(queued) <= 320, queued
