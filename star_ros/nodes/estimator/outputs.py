"""The estimator's typed outputs, pre-serialized: ``phase`` (star_ros_interfaces/PhaseEstimate),
``predicted_state`` (StatePrediction) and ``phase/change`` (PhaseChange).

At 1 kHz, converting a Python message to C and serializing it costs more than the filter step.
:class:`CdrTemplate` serializes a message once with probe values in its per-step fields, finds
where each probe landed in the CDR bytes, and per step writes the new values into that buffer
in place (numpy views for the arrays, ``struct.pack_into`` for the scalars); the publisher gets
the bytes, as a serialized message.  A round trip through rclpy's deserializer checks every
template when it is built; should it not give the message back (an encoding this does not
know), the message object itself is filled and published instead.
"""
from __future__ import annotations

import math
import struct

import numpy as np

_SCALAR = {'i32': struct.Struct('<i'), 'u64': struct.Struct('<Q'), 'f64': struct.Struct('<d')}
_STAMP = struct.Struct('<iI')
_NS = 1_000_000_000


class CdrTemplate:
    """One message type with fixed array lengths; ``slots`` are the per-step fields:
    ``(field, kind[, length])`` with kind 'f64s' (float64 array of that length), 'i32', 'u64',
    'f64'; ``header.stamp`` always is one."""

    def __init__(self, msg, slots):
        from rclpy.serialization import deserialize_message, serialize_message
        self.msg, self.slots = msg, list(slots)
        self._set_all(self._probes(0))
        raw = _exact(bytes(serialize_message(msg)), msg)
        offsets = _locate(raw, [_encode(kind, v) for (_, kind, *_), v in
                                zip([('stamp', 'stamp')] + self.slots, self._probes(0))])
        self.buf = bytearray(raw) if offsets is not None else None
        if self.buf is not None:
            self._stamp_at = offsets[0]
            self.views, self._scalars, self._arrays = {}, {}, {}
            fmt, pos, first = '<', None, None
            for (name, kind, *size), off in zip(self.slots, offsets[1:]):
                if kind == 'f64s':
                    self.views[name] = np.frombuffer(self.buf, dtype='<f8', count=size[0],
                                                     offset=off)
                    self._arrays[name] = (struct.Struct(f'<{size[0]}d').pack_into, off)
                    continue
                self._scalars[name] = (_SCALAR[kind].pack_into, off)
                # all scalars in one pack_into when they follow each other (padding between)
                if first is None:
                    first, pos = off, off
                if fmt is not None and off >= pos:
                    fmt += 'x' * (off - pos) + _SCALAR[kind].format[1:]
                    pos = off + _SCALAR[kind].size
                else:
                    fmt = None
            self._pack_scalars = (struct.Struct(fmt).pack_into, first) \
                if fmt is not None and first is not None else None
            # the check: other values written in place must deserialize to the same message
            test = self._probes(1)
            self._set_all(test)
            self._write_all(test)
            if deserialize_message(bytes(self.buf), type(msg)) != msg:
                self.buf = None

    # probe values: distinct per slot and per round, never produced by accident
    def _probes(self, rnd: int):
        out = [1_234_567_891_987_654_321 - rnd * 7_000_000_011]
        for i, (_, kind, *size) in enumerate(self.slots):
            if kind == 'f64s':
                out.append(math.pi * (1 + rnd) + 1000.5 * i + np.arange(size[0]) * math.e)
            elif kind == 'f64':
                out.append(-math.pi * (i + 17.25) - rnd)
            elif kind == 'i32':
                out.append(0x5A5A_0000 + 131 * i - rnd)
            else:
                out.append(0x0123_4567_89AB_0000 + 257 * i + rnd)
        return out

    def _set_all(self, values):
        st = self.msg.header.stamp
        st.sec, st.nanosec = divmod(values[0], _NS)
        for (name, kind, *_), v in zip(self.slots, values[1:]):
            setattr(self.msg, name, v.tolist() if kind == 'f64s' else v)

    def _write_all(self, values):
        self.stamp(values[0])
        for (name, kind, *_), v in zip(self.slots, values[1:]):
            if kind == 'f64s':
                self.views[name][:] = v
            else:
                self.scalar(name, v)

    @property
    def packed(self) -> bool:
        """True: per-step values go into the pre-serialized bytes (the fast path)."""
        return self.buf is not None

    def stamp(self, ns: int) -> None:
        _STAMP.pack_into(self.buf, self._stamp_at, *divmod(ns, _NS))

    def floats(self, name: str, values: list) -> None:
        """An 'f64s' slot from a list of floats (one struct call: cheaper than a numpy
        assignment when the caches are cold, as they are between 1 kHz steps)."""
        pack_into, off = self._arrays[name]
        pack_into(self.buf, off, *values)

    def scalar(self, name: str, value) -> None:
        pack_into, off = self._scalars[name]
        pack_into(self.buf, off, value)

    def scalars(self, *values) -> None:
        """Every scalar slot, in slot order."""
        if self._pack_scalars is not None:
            pack_into, off = self._pack_scalars
            pack_into(self.buf, off, *values)
        else:
            for name, v in zip(self._scalars, values):
                self.scalar(name, v)


def _exact(raw: bytes, msg) -> bytes:
    """``raw`` cut to the message's CDR length: rmw_fastrtps's serialize reports a length up
    to 8 bytes too long for some layouts (an empty float64 sequence after a string), and
    published as is those bytes are a message that strict readers (rosbags) refuse."""
    from rclpy.serialization import deserialize_message
    n = len(raw)
    while n > 4:
        try:
            if deserialize_message(raw[:n - 1], type(msg)) != msg:
                break
        except Exception:       # too short: the deserializer runs out of bytes
            break
        n -= 1
    return raw[:n]


def _encode(kind, value) -> bytes:
    if kind == 'stamp':
        return _STAMP.pack(*divmod(value, _NS))
    if kind == 'f64s':
        return np.asarray(value, dtype='<f8').tobytes()
    return _SCALAR[kind].pack(value)


def _locate(raw: bytes, probes) -> list | None:
    """Offsets of each probe in ``raw`` (each occurring exactly once), or None."""
    offsets = []
    for probe in probes:
        i = raw.find(probe)
        if i < 0 or raw.find(probe, i + 1) >= 0:
            return None
        offsets.append(i)
    return offsets


class EstimateOutputs:
    """The per-step messages of one loaded model (K phases, n state dimensions)."""

    def __init__(self, pub_phase, pub_pred, pub_change, phase_names, state_names, frame_id,
                 covariance: bool):
        from star_ros_interfaces.msg import PhaseChange, PhaseEstimate, StatePrediction
        K, n = len(phase_names), len(state_names)
        self.pub_phase, self.pub_pred, self.pub_change = pub_phase, pub_pred, pub_change
        self.names = list(phase_names)
        scalars = [('switch_probability', 'f64'), ('log_likelihood', 'f64'),
                   ('episode', 'u64'), ('step', 'u64')]

        def estimate(with_posterior):
            m = PhaseEstimate()
            m.header.frame_id = frame_id
            m.phase_names = list(phase_names)
            m.most_likely = -1
            slots = ([('posterior', 'f64s', K), ('most_likely', 'i32')] if with_posterior
                     else [])
            return CdrTemplate(m, slots + [('prior', 'f64s', K)] + scalars)
        # step 0 of an episode has no posterior (an empty array): a template of its own
        self.first, self.estimate = estimate(False), estimate(True)
        p = StatePrediction()
        p.header.frame_id = frame_id
        p.state_names = list(state_names)
        self.prediction = CdrTemplate(p, [('mean', 'f64s', n)]
                                      + ([('covariance', 'f64s', n * n)] if covariance else [])
                                      + [('episode', 'u64'), ('step', 'u64')])
        self.covariance = covariance
        self.change = PhaseChange()
        self.change.header.frame_id = frame_id

    @property
    def packed(self) -> bool:
        return self.first.packed and self.estimate.packed and self.prediction.packed

    def publish_estimate(self, stamp_ns, res, most_likely, episode, step, prior=None,
                         posterior=None) -> None:
        """``res``: the FilterResult (checked finite by the caller); ``most_likely``: the
        argmax of its posterior (-1 without one); ``prior``, ``posterior``: its arrays as
        lists when the caller has them already."""
        post = res.phase_posterior
        t = self.first if post is None else self.estimate
        buf = t.buf
        if buf is None:
            self._publish_object(t, stamp_ns, res, episode, step)
            return
        # CdrTemplate.stamp / floats / scalars, inlined: one call frame instead of five
        _STAMP.pack_into(buf, t._stamp_at, *divmod(stamp_ns, _NS))
        pack, off = t._arrays['prior']
        pack(buf, off, *(res.phase_prior.tolist() if prior is None else prior))
        pack, off = t._pack_scalars or (None, 0)
        if post is not None:
            fill, at = t._arrays['posterior']
            fill(buf, at, *(post.tolist() if posterior is None else posterior))
            values = (most_likely, res.switch_probability, res.log_likelihood, episode, step)
        else:
            values = (res.switch_probability, res.log_likelihood, episode, step)
        if pack is not None:
            pack(buf, off, *values)
        else:
            t.scalars(*values)
        self.pub_phase.publish(bytes(buf))

    def _publish_object(self, t, stamp_ns, res, episode, step):
        m = t.msg
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp_ns, _NS)
        if res.phase_posterior is not None:
            m.posterior = res.phase_posterior.tolist()
            m.most_likely = int(res.phase_posterior.argmax())
        m.prior = res.phase_prior.tolist()
        m.switch_probability = float(res.switch_probability)
        m.log_likelihood = float(res.log_likelihood)
        m.episode, m.step = episode, step
        self.pub_phase.publish(m)

    def publish_prediction(self, stamp_ns, mean, cov, episode, step) -> None:
        """``cov``: (n, n) or None when covariance is off (checked finite by the caller)."""
        t = self.prediction
        if t.buf is None:
            m = t.msg
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp_ns, _NS)
            m.mean = mean.tolist()
            m.covariance = cov.ravel().tolist() if cov is not None else []
            m.episode, m.step = episode, step
            self.pub_pred.publish(m)
            return
        t.stamp(stamp_ns)
        t.views['mean'][:] = mean
        if cov is not None:
            t.views['covariance'][:] = cov.ravel()
        t.scalars(episode, step)
        self.pub_pred.publish(bytes(t.buf))

    def publish_change(self, stamp_ns, previous, current, probability, episode, step) -> None:
        m = self.change
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp_ns, _NS)
        m.previous, m.current = previous, current
        m.previous_name = self.names[previous] if previous >= 0 else ''
        m.current_name = self.names[current]
        m.probability = float(probability)
        m.episode, m.step = episode, step
        self.pub_change.publish(m)
