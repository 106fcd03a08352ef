"""The lockstep device in the caller's process: no DDS, no child processes.

``InProcessDevice`` is what ``sim_node`` does in lockstep, minus the transport: the same
``Simulator`` (scene, overrides, solver, sub-steps), the same command rules
(``dcdea_ros.command_rules``: clamp, NaN, watchdog), the same ``DeviceStepper`` (one compiled call
per controller period while the commands are held), the same outputs (``msg_defs`` labels, the
device's time ``k * dt``). The driver is called at every handshake instant on the state of that
instant, exactly as ``dcdea_ros.testing``'s DDS driver answers ``dcdea/state``; so the two runs
agree (a test checks it to 1e-12). It is a loop over the same ``dcdea_ros.device.Device`` that
``sim_node`` is the transport of (no ROS, no rclpy imported).
``dcdea_ros.testing.virtual_device(..., transport="inprocess")`` uses it; a bag, when asked, is
written with ``dcdea_ros.bag_io``'s writer.
"""

from __future__ import annotations

import collections
import math
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from msg_defs import interface as api
from msg_defs import wire
from sim_core import model

from dcdea_ros.device import Device, StateSample, state_index, topics_without
from dcdea_ros.instrument import SENSED

__all__ = ["InProcessDevice", "InProcessResult", "state_index"]

# publish instants per call of InProcessDevice._loop: Python 3.11 specialises a function's
# bytecode only after it has been entered a few times (not on loop iterations), so a loop run from
# one call stays generic for its whole length (measured: a first 5 s run at 1 kHz ~42x real time,
# the same run once warm ~65x); entered once per chunk, the loop is specialised after a few chunks
_LOOP_CHUNK = 32

Driver = Callable[[float, dict], Sequence[float]]


class _RowState:
    """``[t, u_top, u_bottom, 0, *outputs]`` of one publish instant, read from its row of the run's
    output array when a value is asked for (a ``StateSample``'s values): building the 23-value
    tuple at every 1 kHz handshake cost ~1.5 us, and a driver reads a few of them, if any. The
    row is written once per run, so a sample kept by a driver stays what it was."""

    __slots__ = ("_head", "_row")

    def __init__(self, t_s: float, u: tuple[float, float], row: np.ndarray) -> None:
        self._head = (t_s, u[0], u[1], 0.0)
        self._row = row

    def __getitem__(self, j):
        if type(j) is int and 0 <= j < 4:
            return self._head[j]
        if type(j) is int and j >= 4:
            return self._row.item(j - 4)
        return tuple(self)[j]  # slices, negative indices

    def __len__(self) -> int:
        return 4 + self._row.shape[0]

    def __iter__(self):
        yield from self._head
        yield from self._row.tolist()


class InProcessResult:
    """Every published state and the loop's counters. ``t_ns`` (int64, n) and ``rows`` (n x
    ``len(STATE_FIELDS)``, in ``STATE_FIELDS`` order) are the samples as arrays; ``samples`` is the
    same as ``{t_ns: tuple of values}`` (built on first use)."""

    def __init__(self, t_ns: np.ndarray, rows: np.ndarray, handshakes: int, wall_s: float, calls: int,
                 events: list, bag_counts: dict[str, int] | None = None, truth: np.ndarray | None = None) -> None:
        self.t_ns, self.rows = t_ns, rows
        self.truth = rows if truth is None else truth  # the true rows (the measured ones: ``rows``)
        self.handshakes, self.wall_s, self.calls, self.events, self.bag_counts = (handshakes, wall_s, calls, events,
                                                                                  bag_counts)
        self._samples: dict[int, tuple[float, ...]] | None = None

    @property
    def samples(self) -> dict[int, tuple[float, ...]]:
        if self._samples is None:
            self._samples = dict(zip(self.t_ns.tolist(), map(tuple, self.rows.tolist())))
        return self._samples


class InProcessDevice:
    """One lockstep device: ``run(driver, duration_s)``; parameters as sim_node's (``params``:
    ``max_voltage_v``, ``command_timeout_s``, ``timeout_ramp_v_per_s``, ``flood_rate_hz``).

    The loop per handshake is kept lean: the outputs of each publish instant go straight into a
    row of a preallocated array (one compiled call), the driver gets a ``StateSample`` view of
    that row (no dict built), and the samples, their labels and the last-good rule over
    non-finite rows are made once, vectorised, at the end."""

    def __init__(self, scene: str, *, overrides: dict[str, Any] | None = None, solver: str = "ros2",
                 n_substeps: int = 1, control_rate_hz: float = 1000.0, period_steps: int = 1,
                 publish_every: int | None = None, params: dict[str, Any] | None = None,
                 instrument=None, faults=None) -> None:
        cfg = dict(params or {})
        cfg.update(solver=solver, n_substeps=int(n_substeps), control_rate_hz=float(control_rate_hz))
        self.device = Device(scene, cfg, overrides=overrides, instrument=instrument, faults=faults)
        self.scene, self.sim, self.guard, self.stepper = (self.device.scene, self.device.sim, self.device.guard,
                                                          self.device.stepper)
        self.dt_ns = self.device.dt_ns
        self.period_steps = int(period_steps)
        self.publish_every = int(publish_every or period_steps)
        if self.period_steps < 1 or self.publish_every < 1 or self.period_steps % self.publish_every:
            raise ValueError(f"publish every {self.publish_every} control steps must divide the handshake period "
                             f"of {self.period_steps} (the driver answers the state of each handshake)")
        self._labels = [label for label, _ in api.STATE_FIELDS]
        self._state_index = state_index(self.scene.has_leg)
        self._state_list = self._state_index.tolist()  # the same, as a list (the bag row gather)
        # label -> position in [t, u_top, u_bottom, 0, *model outputs] (what a StateSample reads)
        self._positions = {label: int(j) for label, j in zip(self._labels, self._state_index)}
        self._rule = self.device.last_good  # the last-good rule over STATE_FIELDS rows, across runs

    def current_state(self) -> tuple[float, ...]:
        """The ``dcdea/state`` values of the current instant (``Device.raw_row``: the Simulator's
        outputs at the device's time ``k * dt``); non-finite values as they are."""
        return self.device.raw_row()

    def run(self, driver: Driver, duration_s: float, bag: str | Path | None = None, storage: str = "mcap",
            record: Sequence[str] = ("state", "rod_state", "joint_states", "top_voltage_cmd",
                                     "bottom_voltage_cmd", "clock")) -> InProcessResult:
        """Step to ``duration_s`` (simulated), calling ``driver(t_s, state)`` at every handshake.

        A handshake publishes the state of its instant (the last good one when an output is
        non-finite; nothing before the first good one), the driver answers it, the
        ``CommandGuard`` takes both commands, and the device advances to the next publish instant
        in one ``DeviceStepper.advance``. ``state`` is a ``dcdea_ros.testing.StateSample`` (a
        read-only mapping over the row, as the DDS driver gets)."""
        end_ns = int(round(float(duration_s) * 1e9))
        stepper, every = self.stepper, self.publish_every
        meas, measuring = None, self.device.measuring
        if measuring:
            if not self._fast_instrument() or bag is not None:  # faults, a delay between publish instants, a bag
                return self._run_measured(driver, end_ns, bag, storage, record)
            if self.device.instrument.alters_samples:  # else (the amplifier alone) measured = true
                meas = _Measurement(self, self._publish_count(stepper.k, end_ns))
        # publish instants up to the first at/after the end
        cap = max(0, -(-end_ns // self.dt_ns) - stepper.k) // every + 2
        Y = np.empty((cap, model.N_OUT))  # the raw outputs of every publish instant
        ks: list[int] = []  # its control step
        us: list[tuple[float, float]] = []  # its applied supply voltages
        last_good = self._z_of(self._rule.last)  # the last good sample, or None
        events: list = []
        writer = _BagOut(bag, storage, self.scene, record) if bag is not None else None
        self.sim.bind_rows(Y)  # each advance writes the next publish instant's outputs into its row
        if meas is not None:
            self.stepper.after_step = None  # the delay line: rows of Y (see _Measurement)
        handshakes = 0
        wall0 = time.perf_counter()
        try:
            done, filled = False, False
            while not done:  # in chunks: see _LOOP_CHUNK
                last_good, n, done, filled = self._loop(driver, end_ns, Y, ks, us, last_good, events, writer,
                                                        filled, meas)
                handshakes += n
        except BaseException:
            if meas is not None:
                meas.abandon()  # the noise stream as if only the samples given out had been drawn
            raise
        finally:
            counts = writer.close() if writer is not None else None
            self.sim.bind_rows(None)
            if meas is not None:
                self.device._configure()  # the stepper's hooks back
        t_ns_rows, rows = self._published(ks, us, Y[:len(ks)])
        if measuring:
            if len(rows) != len(ks):
                raise RuntimeError("non-finite outputs before any good sample")  # no noise row to give them
            if meas is not None:
                measured = meas.finish(rows)
            else:  # what Device.read would measure: the true rows (the sensors' last row kept as it keeps it)
                measured = rows.copy()
                if len(rows):
                    self.device.sensors.previous = tuple(rows[-1].tolist())
            return InProcessResult(t_ns_rows, measured, handshakes, time.perf_counter() - wall0, stepper.calls,
                                   events, counts, rows)
        return InProcessResult(t_ns_rows, rows, handshakes, time.perf_counter() - wall0, stepper.calls, events,
                               counts)

    def _run_measured(self, driver: Driver, end_ns: int, bag, storage: str, record: Sequence[str]) -> InProcessResult:
        """``run`` with an instrument or faults: at each publish instant ``Device.read`` (the measured
        row, as sim_node publishes it), its true row kept beside it; a dropped-out signal's topics
        are left out of the bag, as sim_node leaves them unpublished."""
        dev, every, period = self.device, self.publish_every, self.period_steps
        dt_ns, dt_s = self.dt_ns, self.device.dt_s
        writer = _BagOut(bag, storage, self.scene, record) if bag is not None else None
        ks: list[int] = []
        rows: list[tuple[float, ...]] = []
        truth: list[tuple[float, ...]] = []
        events: list = []
        handshakes, row = 0, None
        wall0 = time.perf_counter()
        try:
            while True:
                k = dev.k
                t_ns = k * dt_ns
                handshake = k % period == 0
                if writer is not None and handshake:
                    writer.clock(t_ns)
                if k % every == 0:
                    measured, _ = dev.read()
                    if measured is not None:
                        row = measured
                        ks.append(k)
                        rows.append(measured)
                        truth.append(dev.truth)
                        if writer is not None:
                            writer.outputs(measured, t_ns, dropped=dev.dropped)
                if t_ns >= end_ns:
                    break
                if handshake:
                    if row is None:
                        raise RuntimeError(f"non-finite outputs at t={k * dt_s:.6f} s before any good sample")
                    top, bottom = driver(row[0], StateSample(row))
                    top, bottom = float(top), float(bottom)
                    dev.write(top, bottom, k * dt_s)
                    handshakes += 1
                    if writer is not None:
                        writer.commands(t_ns, top, bottom)
                ev = dev.advance(every - k % every)
                if ev:
                    events.extend(ev)
        finally:
            counts = writer.close() if writer is not None else None
        n = len(self._labels)
        return InProcessResult(np.asarray(ks, dtype=np.int64) * dt_ns, np.array(rows, dtype=float).reshape(-1, n),
                               handshakes, time.perf_counter() - wall0, self.stepper.calls, events, counts,
                               np.array(truth, dtype=float).reshape(-1, n))

    def _publish_count(self, k0: int, end_ns: int) -> int:
        """The publish instants ``run`` visits from step ``k0`` to ``end_ns``: ``k0`` (when it is one), then
        every ``publish_every``-th step up to the first at or after the end."""
        every = self.publish_every
        k_end = -(-end_ns // self.dt_ns)  # the first step at or after the end
        if k0 >= k_end:
            return 1 if k0 % every == 0 else 0
        first = -(-k0 // every) * every
        return (-(-k_end // every) * every - first) // every + 1

    def _fast_instrument(self) -> bool:
        """The instrument without faults, its delay a whole number of publish instants that are all
        handshakes (or no delay): the lean loop with ``_Measurement`` gives what ``Device.read``
        would (a test checks it bit for bit); else ``_run_measured``."""
        dev = self.device
        if not self.fast_instrument or dev.faults.configured:
            return False
        return dev.delay_steps == 0 or (self.publish_every == 1 and self.period_steps == 1)

    #: class switches: the lean loop for an instrument (False: always Device.read per instant)
    fast_instrument = True

    def _loop(self, driver: Driver, end_ns: int, Y: np.ndarray, ks: list, us: list, last_good, events: list,
              writer, filled: bool, meas=None) -> tuple:
        """Up to ``_LOOP_CHUNK`` publish instants of ``run``: (last_good, handshakes, finished, filled).

        ``filled``: the next row of Y already holds the outputs of the next publish instant (the
        advance to it wrote them, in the step's own compiled call); else they are computed."""
        stepper, sim, advance = self.stepper, self.sim, self.stepper.advance
        top_guard, bottom_guard = self.guard.channels
        dt_ns, dt_s, period, every, positions = (self.dt_ns, stepper.dt_s, self.period_steps, self.publish_every,
                                                 self._positions)
        state_list = self._state_list
        pub_append = meas.pub.append if meas is not None and meas.delay else None  # the delay line
        handshakes = 0
        for _ in range(_LOOP_CHUNK):
            k = stepper.k
            t_ns = k * dt_ns
            handshake = k % period == 0
            if writer is not None and handshake:
                writer.clock(t_ns)
            if k % every == 0:
                i = len(ks)
                if not filled:
                    sim.output_vector(Y[i])
                ks.append(k)
                u = stepper.u_applied
                us.append(u)
                if handshake or writer is not None:  # the state published now, for the driver or the bag
                    if filled and sim.row_finite:  # the step that wrote the row found it finite
                        last_good = _RowState(k * dt_s, u, Y[i])  # t as DeviceStepper.t_s
                    else:
                        z = (k * dt_s, *u, 0.0, *Y[i].tolist())
                        good = self._rule.is_good([z[j] for j in state_list])
                        last_good = z if good else self._last_good_before(i, Y, ks, us)
                    if writer is not None and last_good is not None:  # the sample published now
                        writer.outputs([last_good[j] for j in state_list], t_ns)
                    if pub_append is not None:
                        pub_append(last_good)
            if t_ns >= end_ns:
                return last_good, handshakes, True, False
            if handshake:
                if last_good is None:
                    raise RuntimeError(f"non-finite outputs at t={k * dt_s:.6f} s before any good sample")
                t_s = k * dt_s
                t_pub = last_good[0]
                if meas is None:
                    state = StateSample(last_good, positions)
                else:
                    state = _MeasuredSample(meas, len(ks) - 1, last_good, t_pub)
                top, bottom = driver(t_pub, state)
                top, bottom = float(top), float(bottom)
                top_guard.submit(top, t_s)
                bottom_guard.submit(bottom, t_s)
                handshakes += 1
                if writer is not None:
                    writer.commands(t_ns, top, bottom)
            # to the next publish instant (every | period), its outputs into its row
            ev = advance(every - k % every, None, None, len(ks))
            filled = True
            if ev:
                events.extend(ev)
        return last_good, handshakes, False, filled

    def _z(self, ks: list[int], us: list[tuple[float, float]], Y: np.ndarray) -> np.ndarray:
        """``[t, u_top, u_bottom, 0, *outputs]`` of every row (t = k * dt, as ``DeviceStepper.t_s``)."""
        z = np.empty((len(ks), 4 + Y.shape[1]))
        z[:, 0] = np.asarray(ks, dtype=np.int64) * self.stepper.dt_s
        z[:, 1:3] = np.asarray(us, dtype=float).reshape(len(us), 2)
        z[:, 3] = 0.0
        z[:, 4:] = Y
        return z

    def _z_of(self, row: tuple[float, ...] | None) -> tuple[float, ...] | None:
        """A ``STATE_FIELDS`` row laid out as ``[t, u_top, u_bottom, 0, *outputs]`` (what the loop's
        samples index; the outputs outside the state are NaN)."""
        if row is None:
            return None
        z = np.full(4 + model.N_OUT, np.nan)
        z[self._state_index] = row
        return tuple(z.tolist())

    def _last_good_before(self, i: int, Y: np.ndarray, ks: list[int], us: list) -> tuple[float, ...] | None:
        """The last good sample before row ``i`` of this run (else the previous run's): the state a
        non-finite instant publishes again (``LastGoodRule.last_of``)."""
        rows = self._z(ks[:i], us[:i], Y[:i])[:, self._state_index]
        return self._z_of(self._rule.last_of(rows))

    def _published(self, ks: list[int], us: list, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The rows as published (``STATE_FIELDS`` order): ``LastGoodRule.take_rows`` (a row with a
        non-finite value repeats the last good one, of this run, else of the previous run; none
        before the first good one)."""
        keep, rows = self._rule.take_rows(self._z(ks, us, Y)[:, self._state_index])
        t_ns = np.asarray(ks, dtype=np.int64)[keep] * self.dt_ns
        return t_ns, rows


class _Measurement:
    """The instrument's sensors in the lean loop (``Device.read``'s measurement, bit for bit): the
    driver's sample at publish instant i (``_MeasuredSample``) is a view of the true sample of
    instant i - delay (rows of this run, else the previous run's) plus noise row i of the device's
    ``Sensors``, the stroke quantised; the measured rows of the run are made at the end from the
    published true rows.

    The noise rows of all ``n`` publish instants of the run are drawn at its start, in one call
    (``Sensors.noise_rows``: the rows ``n`` single draws would give, in the same order); a run
    that raises gives back the rows of the instants it did not reach (``abandon``), so the stream
    is where per-sample draws would have left it."""

    def __init__(self, dev: "InProcessDevice", n: int) -> None:
        self.dev, device = dev, dev.device
        self.sensors = device.sensors
        self.delay = device.delay_steps // dev.publish_every
        inst = device.instrument
        pos = self.positions = dev._positions
        sigma = {"stroke": inst.stroke_noise_m, "current": inst.current_noise_a, "voltage": inst.voltage_noise_v}
        self.noisy = [(j, label, sigma[group]) for j, (group, label) in enumerate(SENSED) if sigma[group] > 0]
        self.add = {pos[label]: (j, s) for j, label, s in self.noisy}  # z position -> (noise column, sigma)
        self.stroke_z, self.resolution = pos["stroke_m"], inst.stroke_resolution_m
        self.n = n
        self.taken = 0  # noise rows given out in driver samples (what per-sample draws would have drawn)
        self._stream = self.sensors.noise_state() if self.noisy else None
        self.noise = self.sensors.noise_rows(n) if self.noisy else None  # row i: publish instant i of this run
        # the delay line: the true samples (z layout) of the last delay + 1 handshakes, oldest first (bounded:
        # a list of every sample of a run kept the collector busy, +30 % CPU per handshake at 20 s runs)
        self.pub: collections.deque = collections.deque(getattr(dev, "_fast_carry", ()), maxlen=self.delay + 1)

    def abandon(self) -> None:
        """The run stopped early: the noise stream back to ``taken`` rows drawn."""
        if self._stream is not None:
            self.sensors.set_noise_state(self._stream)
            self.sensors.noise_rows(self.taken)

    def finish(self, truth: np.ndarray) -> np.ndarray:
        """The measured rows (STATE_FIELDS order) of the run's published true rows."""
        dev, n = self.dev, len(truth)
        if n != self.n:
            raise RuntimeError(f"{n} publish instants, {self.n} noise rows drawn")  # _publish_count is wrong
        noise = self.noise
        carry = getattr(dev, "_fast_carry_rows", None)
        if carry is None:
            carry = np.repeat(truth[:1], self.delay, axis=0)
        src = np.vstack((carry, truth)) if self.delay else truth
        out = src[:n].copy()
        out[:, 0] = truth[:, 0]
        at = self.sensors.at
        for j, label, s in self.noisy:
            out[:, at[label]] += s * noise[:, j]
        if self.resolution > 0:
            col = at["stroke_m"]
            out[:, col] = np.floor(out[:, col] / self.resolution + 0.5) * self.resolution
        if self.delay:  # the next run publishes this run's last instant again: the delay line before it
            dev._fast_carry = list(self.pub)[:-1]
            dev._fast_carry_rows = src[-self.delay - 1:-1]
        device = dev.device
        if n:
            self.sensors.previous = tuple(out[-1].tolist())
            if device._ring is not None:  # the device's delay line as Device.read would have left it
                device._ring.extend(tuple(r) for r in src[-(device.delay_steps + 1):].tolist())
        return out


class _MeasuredSample(StateSample):
    """The driver's measured sample of publish instant ``i`` (a ``StateSample``, read when asked
    for): the true sample ``delay`` instants earlier (``current``: this instant's), stamped
    ``t_s``, plus noise row ``i``, the stroke quantised. One object per handshake, as the ideal
    loop's ``StateSample``."""

    __slots__ = ("_src", "_t", "_i", "_m")

    def __init__(self, meas: _Measurement, i: int, current, t_s: float) -> None:
        # what a handshake pays is this (the noise is looked up when a value is read). The delay line's
        # oldest sample is the one ``delay`` handshakes before this (or the first, early in a first run)
        self._m, self._i, self._t = meas, i, t_s
        self._src = meas.pub[0] if meas.delay else current
        meas.taken = i + 1

    def __getitem__(self, label: str) -> float:
        m = self._m
        j = m.positions[label]
        if j == 0:
            return self._t
        v = self._src[j]
        add = m.add.get(j)
        if add is not None:
            v += add[1] * m.noise.item(self._i, add[0])
        if j == m.stroke_z and m.resolution > 0:
            v = math.floor(v / m.resolution + 0.5) * m.resolution
        return v

    def __iter__(self):
        return iter(self._m.positions)

    def __len__(self) -> int:
        return len(self._m.positions)


class _BagOut:
    """The topics the recorder would have recorded, written with ``dcdea_ros.bag_io.BagWriter``,
    logged at simulated time: the CDR bytes sim_node publishes (``msg_defs.wire``), canonical as
    the recorder writes them."""

    def __init__(self, path, storage: str, scene, record: Sequence[str]) -> None:
        from dcdea_ros.bag_io import BagWriter

        keys = [k for k in record if k != "diagnostics" and (k != "joint_states" or scene.has_leg)]
        self._writer = BagWriter(path, storage=storage).open()
        self._names = {}
        for key in keys:
            spec = api.topic(key)
            self._names[key] = api.absolute_name("/", spec.name)
            self._writer.add_topic(self._names[key], spec.type_name)  # no offered QoS: nothing was offered
        self._wire = wire.OutputWire(scene.has_leg)
        self._out_keys = [k for k in self._wire.keys if k in self._names]

    def clock(self, t_ns: int) -> None:
        if "clock" in self._names:
            self._writer.write_raw(self._names["clock"], t_ns, wire.clock_bytes(t_ns), checked=True)

    def outputs(self, row: Sequence[float], t_ns: int, dropped: Sequence[str] = ()) -> None:
        """The outputs of ``row`` (``STATE_FIELDS`` order), stamped at its own time, logged at t_ns;
        none of the topics that carry a ``dropped`` signal (``device.topics_without``)."""
        keys = topics_without(self._out_keys, dropped) if dropped else self._out_keys
        data = self._wire.fill_row(row, int(round(row[0] * 1e9)), keys)
        for key in keys:
            self._writer.write_raw(self._names[key], t_ns, data[key], checked=True)

    def commands(self, t_ns: int, top: float, bottom: float) -> None:
        for key, v in (("top_voltage_cmd", top), ("bottom_voltage_cmd", bottom)):
            if key in self._names:
                self._writer.write_raw(self._names[key], t_ns, wire.float64_bytes(v), checked=True)

    def close(self) -> dict[str, int]:
        counts = self._writer.counts()
        self._writer.close()
        return counts
