"""The torch module that :mod:`nfarm.control.export` writes as its ONNX graph (:class:`Controller`); that module's
docstring says how it re-states :meth:`NeuroFuzzyController.act`.

Its geometry is :mod:`nfarm.world.task`'s array functions (``fkine_all``, ``clearance``, ``observe``,
``world_from_obs``, ``nearest_on_segment``) and :func:`nfarm.control.reactive.repulsion_of`, run on
torch (``xp=torch``). The safety layers and the damped-least-squares steps stay written here: their one
copy is the numba row kernels of :mod:`nfarm.control.realtime`, which ONNX cannot trace, so each
method below is the traced counterpart of the kernel it names, and tests/test_export.py holds them
together."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from nfarm.control import reactive
from nfarm.control.fuzzy import input_normalizer, output_normalizer
from nfarm.control.neurofuzzy import NeuroFuzzyController
from nfarm.world import task as task_geometry


class Controller(torch.nn.Module):
    """``model.act`` (n, 7) -> (n, 3), or with a memory ``model.act_with_memory``, in torch."""

    def __init__(self, model: NeuroFuzzyController) -> None:
        super().__init__()
        spec, task = model.spec, model.task
        self.fuzzy, self.defuzzifier, self.heuristics = spec.fuzzy, spec.defuzzifier, model.heuristics
        self.members, self.drivers = spec.members, len(model.drivers)
        self.max_step, self.radius = task.max_step, task.obstacle_radius
        self.keep = task.obstacle_radius + model.margin  # the clearance the layers keep
        self.settings = reactive.LAYER_SETTINGS  # their other settings, as they are now
        self.register_all(self.rule_bases(model), np.float32)
        self.width, self.per = self.w2t.shape[1], self.w2t.shape[2]  # each rule base's last hidden layer, outputs
        self.register_all(self.constants(model), np.float64)

    @staticmethod
    def rule_bases(model: NeuroFuzzyController) -> dict[str, np.ndarray]:
        """Each rule base's own blocks (float32, as nfarm.control.realtime), shaped for batched products."""
        w1t, b1, wh, bh, w2, b2 = model.compiled.blocks()
        members, per, width = w2.shape
        return {
            "w1t": w1t,
            "b1": b1,
            "wht": wh.transpose(0, 1, 3, 2),
            "bh": bh.reshape(len(bh), members, 1, width),
            "w2t": w2.transpose(0, 2, 1),
            "b2": b2.reshape(members, 1, per),
        }

    @staticmethod
    def constants(model: NeuroFuzzyController) -> dict[str, np.ndarray]:
        """The normalisers, the task's limits and links, and a fuzzy model's centres."""
        spec, task = model.spec, model.task
        inputs, outputs = input_normalizer(task), output_normalizer(task)
        constants = {
            "in_low": inputs.low,
            "in_span": inputs.high - inputs.low,
            "out_low": outputs.low,
            "out_span": outputs.high - outputs.low,
            "qlim": task.qlim,
            "lengths": np.asarray(task.link_lengths, dtype=float),
        }
        if spec.fuzzy:
            constants["in_centres"] = spec.input_centres() if model.input_centres is None else model.input_centres
            constants["out_centres"] = spec.output_centres()
        return constants

    def register_all(self, values: dict[str, np.ndarray], dtype: type) -> None:
        for name, value in values.items():
            self.register_buffer(name, torch.as_tensor(np.array(value, dtype=dtype)))

    def forward(self, obs: Any, memory: Any = None) -> Any:
        if memory is None:
            return self.guard(obs) if self.heuristics else self.raw(obs)
        # -- escape (nfarm.control.heuristics.drive) --
        best, since, driver = memory.unbind(-1)
        distance = torch.sqrt(obs[:, 5] ** 2 + obs[:, 6] ** 2)
        closer = distance < best - self.settings.progress
        best = torch.where(closer, distance, best)
        since = torch.where(closer, 0.0, since + 1)
        stuck = since >= self.settings.stuck_steps
        driver = torch.where(stuck, torch.remainder(driver + 1, self.drivers), driver)
        since = torch.where(stuck, 0.0, since)
        return self.guard(obs, driver), torch.stack([best, since, driver], dim=-1)

    # -- the network (nfarm.control.network / nfarm.control.fuzzy) ----------------------

    def raw(self, obs: Any, driver: Any = None) -> Any:
        """The committee's command, or with ``driver`` each row's driver's (0: the committee,
        k: rule base k - 1 alone; the reactive driver's rows get the last rule base's)."""
        u = torch.clamp((obs - self.in_low) / self.in_span, 0.0, 1.0)
        x = _triangular(u, self.in_centres).flatten(1) if self.fuzzy else u
        # the rule bases in float32, as nfarm.control.realtime: (members, n, width), their output
        # memberships' sigmoid in float64
        hidden = torch.sigmoid(x.float() @ self.w1t + self.b1)
        hidden = hidden.reshape(hidden.shape[0], self.members, self.width).transpose(0, 1)
        for layer in range(self.wht.shape[0]):
            hidden = torch.sigmoid(hidden @ self.wht[layer] + self.bh[layer])
        y = torch.sigmoid((hidden @ self.w2t + self.b2).double()).transpose(0, 1)  # (n, members, per)
        if driver is None:
            y = y.mean(dim=1)  # a committee's memberships averaged
        else:
            y = torch.cat([y.mean(dim=1, keepdim=True), y], dim=1)  # the average, then each rule base
            index = torch.clamp(driver, max=self.members).long()[:, None, None].expand(-1, 1, y.shape[2])
            y = torch.gather(y, 1, index)[:, 0]
        if self.fuzzy:
            mu = y.reshape(y.shape[0], 3, -1)
            defuzzify = _local_centroid if self.defuzzifier == "local" else _centroid
            y = defuzzify(mu, self.out_centres)
        step = self.out_low + y * self.out_span
        return torch.clamp(step, -self.max_step, self.max_step)

    # -- the heuristics (nfarm.control.heuristics) ------------------------------

    def guard(self, obs: Any, driver: Any = None) -> Any:
        """The safety layers: the traced counterpart of ``nfarm.control.realtime._guard`` (numba row
        kernels cannot be an ONNX graph, so the layers stay here in torch, every branch taken for every
        row and chosen with ``where``, a layer that no row calls for skipped: :func:`_where_any`);
        tests/test_export.py holds them together."""
        step = self.raw(obs, driver)
        theta, obstacle, goal = self.world_from_obs(obs)
        reactive = None if driver is None else driver == self.drivers - 1  # escape's last driver
        if reactive is not None:
            step = self.reactive_where(reactive, step, theta, obstacle, goal)
        if "oscillation" in self.heuristics:
            after = self.raw(self.observe(theta + step, obstacle, goal), driver)
            dot = torch.sum(step * after, dim=-1)
            norms = torch.linalg.vector_norm(step, dim=-1) * torch.linalg.vector_norm(after, dim=-1)
            reverses = dot < self.settings.reversal * torch.clamp(norms, min=1e-12)
            if reactive is not None:  # the reactive step's way out of a reversal is itself
                reverses = reverses & ~reactive
            step = self.reactive_where(reverses, step, theta, obstacle, goal)
        if "limits" in self.heuristics:
            step = self.within_limits(theta, step)
        if "approach" in self.heuristics:
            distance = torch.linalg.vector_norm(self.fkine_all(theta)[:, 3] - goal, dim=-1)
            near = distance < self.settings.approach_radius  # no other row takes the direct step
            step = _where_any(near, lambda s: self.approach(theta, s, obstacle, goal, distance, near), step)
        if "slide" in self.heuristics or "collisions" in self.heuristics:
            # both change only a step that is not safe: theta's and theta + step's clearance at once
            clear = self.clearance(torch.stack([theta, theta + step], dim=1), obstacle[:, None, :])
            now, unsafe = clear[:, 0], ~self.kept(clear[:, 1], clear[:, 0])
            step = _where_any(unsafe, lambda s: self.unsafe_layers(theta, s, obstacle, goal, now), step)
        return step

    def reactive_where(self, rows: Any, step: Any, theta: Any, obstacle: Any, goal: Any) -> Any:
        """The reactive step in ``rows``, ``step`` elsewhere (computed only when some row needs it)."""
        return _where_any(
            rows, lambda s: torch.where(rows[:, None], self.reactive_step(theta, obstacle, goal), s), step
        )

    def unsafe_layers(self, theta: Any, step: Any, obstacle: Any, goal: Any, now: Any) -> Any:
        """``slide``, then ``collisions``, of those the model has, on a step that is not safe
        everywhere; ``now``: theta's own clearance."""
        if "slide" in self.heuristics:
            step = self.slide(theta, step, obstacle, goal, now)
        if "collisions" in self.heuristics:
            step = self.avoid_contact(theta, step, obstacle, now)
        return step

    def safe(self, theta: Any, step: Any, obstacle: Any, now: Any) -> Any:
        """Theta + step keeps the margin or, from inside it, comes no closer than ``now``, theta's own
        clearance: the traced counterpart of ``realtime._safe``; tests/test_export.py holds them together."""
        return self.kept(self.clearance(theta + step, obstacle), now)

    def kept(self, after: Any, now: Any) -> Any:
        """A clearance ``after`` that keeps the margin or comes no closer than ``now``."""
        return (after >= self.keep) | (after >= now)

    def approach(self, theta: Any, step: Any, obstacle: Any, goal: Any, distance: Any, near: Any) -> Any:
        """The traced counterpart of ``realtime._approach``; ``distance``: the end effector's from the
        goal, ``near``: the rows within the approach radius; tests/test_export.py holds them together."""
        direct = self.step_onto_goal(theta, goal, self.settings.approach_iterations)
        after = torch.linalg.vector_norm(self.fkine_all(theta + direct)[:, 3] - goal, dim=-1)
        closer = near & (after < distance - self.settings.approach_gain)
        take = closer & self.safe(theta, direct, obstacle, self.clearance(theta, obstacle))
        return torch.where(take[:, None], direct, step)

    def slide(self, theta: Any, step: Any, obstacle: Any, goal: Any, now: Any) -> Any:
        """The traced counterpart of ``realtime._slide``; tests/test_export.py holds them together."""
        goalward = self.step_onto_goal(theta, goal, self.settings.slide_iterations)
        normal = self.clearance_gradient(theta, obstacle)
        unit = normal / torch.clamp(torch.sum(normal * normal, -1, keepdim=True), min=1e-12)
        into = torch.clamp(torch.sum(goalward * normal, -1, keepdim=True), max=0.0)
        deficit = self.keep + self.settings.slide_clearance - now
        slide = goalward - into * unit + torch.clamp(deficit, min=0.0)[:, None] * unit
        largest = torch.amax(torch.abs(slide), dim=-1, keepdim=True)
        slide = slide * torch.clamp(self.max_step / torch.clamp(largest, min=1e-12), max=1.0)
        if "limits" in self.heuristics:
            slide = self.within_limits(theta, slide)
        take = ~self.safe(theta, step, obstacle, now) & self.safe(theta, slide, obstacle, now)
        return torch.where(take[:, None], slide, step)

    def clearance_gradient(self, theta: Any, obstacle: Any) -> Any:
        """The traced counterpart of ``realtime._clearance_gradient``; tests/test_export.py holds them together."""
        delta = self.settings.gradient_step
        moved = theta[:, None, :] + delta * torch.eye(3, dtype=theta.dtype)
        probes = torch.cat([moved, theta[:, None, :]], dim=1)
        clear = self.clearance(probes, obstacle[:, None, :])
        return (clear[:, :3] - clear[:, 3:4]) / delta

    def within_limits(self, theta: Any, step: Any) -> Any:
        """The traced counterpart of ``realtime._within_limits``; tests/test_export.py holds them together."""
        margin = self.settings.limit_margin
        low, high = self.qlim[:, 0] + margin, self.qlim[:, 1] - margin
        floor, ceiling = torch.minimum(low, theta), torch.maximum(high, theta)
        return torch.minimum(torch.maximum(theta + step, floor), ceiling) - theta

    def avoid_contact(self, theta: Any, step: Any, obstacle: Any, now: Any) -> Any:
        """The ``collisions`` layer, the traced counterpart of ``realtime._guard``'s last part
        (with ``_away_from_obstacle``); tests/test_export.py holds them together."""
        # every candidate of the kernel's cascade is judged at once: the command, its shorter
        # versions, and the step away from the obstacle
        fractions = (1.0, *self.settings.shorter)
        probes = torch.cat([theta[:, None, :] + step[:, None, :] * f for f in fractions], dim=1)
        clear = self.clearance(probes, obstacle[:, None, :])
        grad = self.clearance_gradient(theta, obstacle)
        largest = torch.amax(torch.abs(grad), dim=-1, keepdim=True)
        away = self.max_step * grad / torch.clamp(largest, min=1e-12)
        if "limits" in self.heuristics:
            away = self.within_limits(theta, away)
        safe = self.kept(clear, now[:, None])
        away_safe = self.safe(theta, away, obstacle, now)
        chosen = torch.where(away_safe[:, None], away, 0.0)
        for k in reversed(range(len(fractions))):
            chosen = torch.where(safe[:, k, None], step * fractions[k], chosen)
        return chosen

    # -- the reactive steps (nfarm.control.reactive) ----------------------------

    def step_onto_goal(self, theta: Any, goal: Any, iterations: int) -> Any:
        """The traced counterpart of ``realtime._step_onto_goal``; tests/test_export.py holds them together."""
        margin = self.settings.limit_margin
        low, high = self.qlim[:, 0] + margin, self.qlim[:, 1] - margin
        step = torch.zeros_like(theta)
        for _ in range(iterations):
            points = self.fkine_all(theta + step)
            pull = self.damped_step(points, goal, self.settings.onto_goal_damping)
            step = torch.clamp(step + pull, -self.max_step, self.max_step)
            step = torch.minimum(torch.maximum(theta + step, low), high) - theta
        return step

    def reactive_step(self, theta: Any, obstacle: Any, goal: Any) -> Any:
        """The traced counterpart of ``realtime._reactive_step``; tests/test_export.py holds them together."""
        points = self.fkine_all(theta)
        step = self.damped_step(points, goal, self.settings.damping) + self.repulsion(points, theta, obstacle)
        largest = torch.amax(torch.abs(step), dim=-1, keepdim=True)
        step = step * torch.clamp(self.max_step / torch.clamp(largest, min=1e-12), max=1.0)
        return torch.minimum(torch.maximum(theta + step, self.qlim[:, 0]), self.qlim[:, 1]) - theta

    def damped_step(self, points: Any, goal: Any, damping: float) -> Any:
        """J^T (J J^T + damping^2 I)^-1 (goal - e), the damped-least-squares step toward the goal: the
        traced counterpart of ``realtime._damped_step`` (its closed-form 2 x 2 solve, not NumPy's
        ``reactive.toward_goal``); tests/test_export.py holds them together."""
        lever = points[:, 3:4, :] - points[:, :3, :]
        jx, jy = -lever[..., 1], lever[..., 0]  # the Jacobian's rows, (n, 3) each
        ex, ey = (goal - points[:, 3, :]).unbind(-1)
        a = torch.sum(jx * jx, -1) + damping**2
        b = torch.sum(jx * jy, -1)
        d = torch.sum(jy * jy, -1) + damping**2
        det = a * d - b * b
        vx, vy = (d * ex - b * ey) / det, (a * ey - b * ex) / det  # (J J^T + D^2 I)^-1 error
        return jx * vx[:, None] + jy * vy[:, None]

    def repulsion(self, points: Any, theta: Any, obstacle: Any) -> Any:
        """NumPy's own formula (``reactive.repulsion_of``), in torch."""
        settings = self.settings
        return reactive.repulsion_of(
            points, obstacle, self.radius, settings.repulsion_range, settings.repulsion_gain, torch
        )

    # -- the task (nfarm.world.task) ------------------------------------------

    def fkine_all(self, theta: Any) -> Any:
        """``nfarm.world.task.fkine_all`` in torch."""
        return task_geometry.fkine_all(theta, self.lengths, torch)

    def observe(self, theta: Any, obstacle: Any, goal: Any) -> Any:
        """``nfarm.world.task.observe`` in torch."""
        return task_geometry.observe(theta, obstacle, goal, self.lengths, torch)

    def world_from_obs(self, obs: Any) -> tuple[Any, Any, Any]:
        """``nfarm.world.task.world_from_obs`` in torch."""
        return task_geometry.world_from_obs(obs, self.lengths, torch)

    def clearance(self, theta: Any, obstacle: Any) -> Any:
        """``nfarm.world.task.clearance`` in torch: theta (..., 3), obstacle (..., 2)."""
        return task_geometry.clearance(theta, obstacle, self.lengths, torch)


def _where_any(rows: Any, layer: Any, step: Any) -> Any:
    """``layer(step)``, a layer that changes ``step`` only in ``rows``, computed only where some row
    is in ``rows`` (an ONNX ``If``): a decision skips the layers its state does not call for, as
    the kernels' branches do."""
    return torch.cond(rows.any(), layer, torch.clone, (step,))


def _triangular(x: Any, centres: Any) -> Any:
    """:func:`nfarm.control.fuzzy.triangular` for x (n, d) and fixed centres (d, k): (n, d, k)."""
    x = torch.minimum(torch.maximum(x, centres[:, 0]), centres[:, -1])[..., None]
    left = torch.cat([centres[:, :1] - 1.0, centres[:, :-1]], dim=1)
    right = torch.cat([centres[:, 1:], centres[:, -1:] + 1.0], dim=1)
    rise = (x - left) / (centres - left)
    fall = (right - x) / (right - centres)
    # the first set's rise and the last one's fall are at least 1 (x within the centres, feet 1
    # beyond them), so the clamp makes them the shoulders NumPy's sets are
    return torch.clamp(torch.minimum(rise, fall), 0.0, 1.0)


def _centroid(mu: Any, centres: Any) -> Any:
    total = mu.sum(-1)
    weighted = (mu * centres).sum(-1)
    return torch.where(total > 0, weighted / torch.where(total > 0, total, 1.0), 0.5)


def _local_centroid(mu: Any, centres: Any) -> Any:
    n = mu.shape[-1]
    around = torch.argmax(mu, dim=-1, keepdim=True) + torch.arange(-1, 2)
    inside = (around >= 0) & (around < n)
    index = torch.clamp(around, 0, n - 1)
    weight = torch.gather(mu, -1, index) * inside
    at = torch.gather(centres.expand(mu.shape), -1, index)
    total = weight.sum(-1)
    return torch.where(total > 0, (weight * at).sum(-1) / torch.where(total > 0, total, 1.0), 0.5)
