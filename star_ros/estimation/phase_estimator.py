"""The estimator's per-step logic without ROS: :class:`PhaseEstimator`.

Fed the assembler's :class:`~star_ros.assembler.Step` s, it runs the online filter, guards
against non-finite results, counts episodes and losses, detects phase changes and hands what
is to be published to an *outputs* object (the node's pre-serialized publishers; a list in
the tests) with three methods::

    publish_estimate(stamp_ns, result, most_likely, episode, step, prior, posterior=None)
    publish_change(stamp_ns, previous, current, probability, episode, step)
    publish_prediction(stamp_ns, mean (n,), cov (n, n) | None, episode, step)

and an attribute ``covariance`` (bool: predictions carry the covariance).

What a step that starts a segment means (``Step.new_episode``): if its ``Step.episode``
differs from the previous step's, an episode began (``episodes`` + 1, published episode
number + 1, step index 0).  Otherwise steps were lost inside the episode (missed steps, a
lost stretch, a dropped step, a clock that stepped back): the filter **restarts from the
prior** (what the offline filter does on the trajectory's segments, so live and offline
agree), counted in ``restarts_after_loss``; the published episode number stays, the published
step index restarts at 0 with the filter (step 0 is where the posterior is empty, as the
message contract says).  Continuing with a
predicted gap was not chosen: the state-dependent transitions need the states of the lost
steps.  A filter error or a non-finite result restarts the filter the same way
(``filter_errors`` / ``non_finite_outputs``); nothing non-finite is published.
"""
from __future__ import annotations

import math
from collections import deque

__all__ = ['PhaseEstimator']


class PhaseEstimator:
    """One online filter over a stream of steps, with its counters.

    Parameters
    ----------
    online_filter
        A :class:`~star_ros.model.OnlineFilter` (``initial_state``, ``update``).
    outputs
        Where estimates go (see the module docstring).
    history
        How many log-likelihoods are kept for the diagnostics' mean.
    """

    def __init__(self, online_filter, outputs, history: int = 2000):
        self.filter = online_filter
        self.outputs = outputs
        self.want_prediction = False     # predictions are computed only while someone listens
        self.filter_state = None         # None: the next step starts the filter from the prior
        self.steps = 0                   # estimates published
        self.last_stamp = 0              # stamp of the last published estimate (ns)
        self.log_likelihoods: deque = deque(maxlen=history)
        self.counters = {'episodes': 0, 'restarts_after_loss': 0, 'filter_errors': 0,
                         'non_finite_outputs': 0}
        self.last_error = ''
        self._last_ml = -1               # most likely phase of the last estimate
        self._k = 0                      # step index since the filter (re)started
        self._episode_of_step = None     # the assembler's episode of the last step

    def reset(self) -> None:
        """The next step starts a new episode (a reset service, a new assembler)."""
        self.filter_state = None
        self._episode_of_step = None

    def restart(self, reason: str = '') -> None:
        """The next step restarts the filter from the prior within the episode (an internal
        error upstream); ``reason`` becomes ``last_error``."""
        self.filter_state = None
        if reason:
            self.last_error = reason

    def _start(self, step) -> None:
        """The filter starts from the prior at this step: an episode, or a loss within one."""
        if step.episode != self._episode_of_step or self.counters['episodes'] == 0:
            self.counters['episodes'] += 1
        else:
            self.counters['restarts_after_loss'] += 1
        self._episode_of_step = step.episode

    def step(self, step) -> bool:
        """Filter one step and publish its estimate; False if nothing was published."""
        online = self.filter
        fs = self.filter_state
        if fs is None or step.new_episode:
            if step.new_episode or self._episode_of_step is None:
                self._start(step)        # else: restarted after an error, counted there
            self._k, self._last_ml = 0, -1
            fs = online.initial_state()
        try:
            res = online.update(fs, step.state, step.action)
        except Exception as exc:         # a bad state (wrong size...): count, restart
            self.counters['filter_errors'] += 1
            self.last_error = f'{type(exc).__name__}: {exc}'.splitlines()[0]
            self.filter_state = None
            return False
        post = res.phase_posterior
        # lists, not numpy calls, from here on: between 1 kHz steps the caches go cold and
        # each numpy call then costs several microseconds
        prior = res.phase_prior.tolist()
        posterior = None if post is None else post.tolist()
        # probabilities lie in [0, 1]: a sum is finite unless one of its terms is not
        check = sum(prior) + res.switch_probability + res.log_likelihood
        if posterior is not None:
            check += sum(posterior)
        if not math.isfinite(check):
            self.counters['non_finite_outputs'] += 1
            self.filter_state = None     # restart the filter rather than carry NaN along
            return False
        self.filter_state = res.state
        ep, k, stamp = self.counters['episodes'], self._k, step.stamp_ns
        self._k = k + 1
        self.steps += 1
        self.last_stamp = stamp
        out = self.outputs
        if posterior is None:
            out.publish_estimate(stamp, res, -1, ep, k, prior)
        else:
            ml = posterior.index(max(posterior))     # the first maximum, as argmax gives
            out.publish_estimate(stamp, res, ml, ep, k, prior, posterior)
            if ml != self._last_ml:
                out.publish_change(stamp, self._last_ml, ml, posterior[ml], ep, k)
                self._last_ml = ml
            self.log_likelihoods.append(res.log_likelihood)
        if self.want_prediction and step.action_known:
            self._predict(res, stamp, ep, k)
        return True

    def _predict(self, res, stamp: int, ep: int, k: int) -> None:
        mean = res.predicted_mean
        cov = res.predicted_cov if self.outputs.covariance else None
        if math.isfinite(mean.sum() + (cov.sum() if cov is not None else 0.0)):
            self.outputs.publish_prediction(stamp, mean, cov, ep, k)
        else:
            self.counters['non_finite_outputs'] += 1
