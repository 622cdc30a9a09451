"""Where the axes go when a move did not end where it was planned to: only along checked paths.

Every setpoint of a plan was checked inside the measurement device's subspace (with margins for a
wrong nominal model); a straight line in slider space between two of them was not. So:

- `retreat`: after the live guard held a move part-way, back along that move's own setpoints,
  from the one nearest to where the axes stand to the move's start (the previous posture), timed
  by the move's own time law run backwards (its speed and acceleration limits hold in reverse;
  the first reversed setpoint asks the held axes for the speed the move had there, which the
  servo controllers' own acceleration limit takes up);
- `approach`: when a move is to begin and the axes do not stand at its start (a resumed run, a
  posture skipped after a guard stop), from wherever they stand (placed by the nominal forward
  kinematics) to where the move ends, a move planned and checked like the plan's own (directly,
  or through the plan's start when the direct line leaves the subspace).

Not handled here: axes that are not near any setpoint of the move (they left the path: the caller
stops), and a start that is itself outside the subspace (PlanError: the caller stops).
"""

from __future__ import annotations

import numpy as np

from calib import forward_kinematics
from daq.runtime import Move
from sequencer import PlanError
from sequencer.plan import Plan
from sequencer.trajectory import plan_moves

ON_PATH = 1e-3  # m: the axes count as on a move's path within this of one of its setpoints


def retreat(move: Move, sliders_now: np.ndarray, tol: float = ON_PATH) -> Move | None:
    """Back along `move` from where the axes stand to its start; None when they are not within
    `tol` (every slider) of one of its setpoints."""
    if move.start_sliders is None or len(move.sliders) == 0:
        return None
    d = np.max(np.abs(move.sliders - np.asarray(sliders_now)[None]), axis=1)
    k = int(np.argmin(d))
    if not d[k] <= tol:
        return None
    path = np.vstack([move.sliders[k::-1], move.start_sliders[None]])
    t = np.concatenate([move.times[k::-1], [0.0]])
    times = t[0] - t
    # the first setpoint is where the axes were held: start from the next one
    return Move(move.index, move.pose_cmd, times[1:] - times[1], path[1:], None)


def approach(plan: Plan, move: Move, sliders_now: np.ndarray) -> Move:
    """Instead of `move`, a checked move from the axes at `sliders_now` to where `move` ends
    (its pose); raises PlanError when neither the direct move nor one through the plan's start
    stays inside the subspace, or the nominal cannot place the axes."""
    g, spec = plan.model, plan.spec
    here = forward_kinematics(g, np.asarray(sliders_now)[None], plan.start[None])
    if not here.all_converged:
        raise PlanError("resume", "the nominal model cannot place the axes where they stand")
    target = move.pose_cmd
    limits = plan.limits
    last: PlanError | None = None
    for path in (
        np.vstack([here.poses, target[None]]),
        np.vstack([here.poses, plan.start[None], target[None]]),
    ):
        try:
            mv = plan_moves(g, limits, spec.motion, path)
        except PlanError as exc:
            last = exc
            continue
        # one move (or two joined): setpoint times run on across the joins
        times, sliders = [], []
        t0 = 0.0
        for k in range(len(mv)):
            a, b = int(mv.setpoint_offsets[k]), int(mv.setpoint_offsets[k + 1])
            times.append(mv.setpoint_time[a:b] + t0)
            sliders.append(mv.setpoint_sliders[a:b])
            t0 += float(mv.duration[k])
        t, q = np.concatenate(times), np.vstack(sliders)
        return Move(move.index, target, t, q, np.asarray(sliders_now), "approach")
    assert last is not None
    raise last
