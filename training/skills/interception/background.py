"""The interception controller with its planning in a worker process, for real time.

A plan (training.skills.interception.planner) flies the ball and dozens of candidate
returns through the world's ball model: for one ball that is mostly numpy's per-call
overhead, a few hundred milliseconds, several 33 ms control steps. Live play (the
viewer) cannot stop the world that long. Here the plan is made in a second process
from the state of the step that asked for it, while the world goes on; the
controller holds its last plan (or the ready pose) meanwhile and takes the new one
when it is done, its contact time counted from the step that uses it (in control
steps of the world, so a world stepped faster than real time gets its plans later
in its own time).

Not deterministic: when a plan arrives depends on the machine's load. Matches,
benches and training use InterceptionController, which plans at once.
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing
import os
import threading
import time
import weakref

import numpy as np

from data_schemas.skills import SKILLS
from training.skills.interception import planner
from training.skills.interception.controller import InterceptionController


def _plan_in_worker(args):
    return planner.plan(*args[:-2], side=args[-2], bounced=args[-1])


def _exit_with_parent(parent: int) -> None:
    """In the worker: leave as soon as the process that made it is gone (killed, or
    stopped without closing the pool), rather than live on as an orphan."""
    def watch():
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(0)
    threading.Thread(target=watch, daemon=True).start()


def _warm_worker() -> bool:
    from training.skills.interception import reach
    reach.reach_maps()      # loaded once in the worker, not in the first real plan
    return True


class BackgroundPlanningController(InterceptionController):
    """InterceptionController whose plans come from a worker process (see the module)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        # spawn: the worker imports only the planner, not this process's MuJoCo and torch state
        self.pool = concurrent.futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                                           initializer=_exit_with_parent, initargs=(os.getpid(),))
        self.pool.submit(_warm_worker).result()
        # the worker goes with the controller, closed or not
        self._finalizer = weakref.finalize(self, self.pool.shutdown, wait=False, cancel_futures=True)
        self.pending: dict[int, tuple] = {}     # world -> (future, ball generation, step asked)
        self.generation = np.zeros(0, int)
        self.steps = 0

    def _ensure(self, n: int) -> None:
        if n != self.n:
            self.generation = np.zeros(n, int)
        super()._ensure(n)

    def reset(self, ids) -> None:
        super().reset(ids)
        self.generation[np.asarray(ids, int)] += 1     # a plan for the old ball is dropped

    def act(self, obs, skill, target_xy, deterministic: bool = True):
        if self.env is not None:
            self._ensure(self.env.n)
            towards = self.side * self.env.ball.vel[:, 0]
            self.generation[(towards > 0) & (self.last_ball_vx <= 0)] += 1    # a new ball
        self.steps += 1
        return super().act(obs, skill, target_xy, deterministic)

    def _plans(self, ids, ball_pos, ball_vel, ball_spin, root_pos, root_mat, skill, target):
        # done plans of the current ball, their contact time counted from now
        ready, plans, now = [], [], self.steps
        for world, (future, generation, asked) in list(self.pending.items()):
            if not future.done():
                continue
            del self.pending[world]
            if generation != self.generation[world]:
                continue
            plan = future.result()
            plan.time = plan.time - (now - asked) * self.env.control_dt
            plan.valid = plan.valid & (plan.time > 0)
            ready.append(world)
            plans.append(plan)
        bounced = self._bounced()
        for world in ids:
            if world not in self.pending:
                args = (ball_pos[world:world + 1], ball_vel[world:world + 1], ball_spin[world:world + 1],
                        root_pos[world:world + 1], root_mat[world:world + 1], [SKILLS[skill[world]]],
                        target[world:world + 1], self.env.ball.params, self.side, bounced[world:world + 1])
                self.pending[world] = (self.pool.submit(_plan_in_worker, args), self.generation[world], now)
        if not ready:
            return np.zeros(0, int), None
        merged = planner.Interception(*(np.concatenate([getattr(p, f.name) for p in plans])
                                        for f in dataclasses.fields(planner.Interception)))
        return np.array(ready), merged

    def close(self) -> None:
        # an explicit close waits for the worker, so its queues' semaphores are released
        # (left to the interpreter's exit, multiprocessing warns of leaked semaphores)
        if self._finalizer.detach():
            self.pool.shutdown(wait=True, cancel_futures=True)
