"""Messages -> model steps ``(s_t, a_t)``; bags -> trajectories.  No rclpy.

ONE piece of code serves the trainer (bags read with ``rosbags``) and the estimator node (live
rclpy messages): both message kinds have the same attribute names, so everything here is
duck-typed (``msg.header.stamp.sec``, ``msg.name``, ``msg.wrench.force.x``...).  The node
subscribes to JointState topics raw and hands over the CDR bytes, which ``cdr`` reads in place
(the stamp and the used columns; any other encoding is deserialized first), with the same
values, checks and counters as the message object.  Modules: ``readers`` (message fields ->
values), ``cdr`` (serialized JointState), ``core`` (:class:`Assembler`: the input path,
``push``), which owns a ``timebase.TimeBase`` (stray stamps, episodes, missed steps), a
``matching.Matcher`` (buffers, pending steps) and a ``matching.StepBuilder`` (:class:`Step` s,
set-point actions), ``report`` (counters, ``stats``, ``hints``), ``offline`` (bags).

Stepping rules (``TaskSpec.step``):

* ``trigger: <topic>`` - one step per message on the trigger topic, at its stamp ``t``.
  Every other topic contributes its message whose stamp is closest to ``t`` within
  ``tolerance``.  The choice is final once that topic has a message stamped ``>= t`` (later
  messages can only be farther away) or stamped beyond ``t + tolerance``; until then the step
  waits (at most ``max_pending`` steps wait; :meth:`Assembler.flush` resolves the rest).
  Steps come out in stamp order.
* ``period: <s>`` - one step per grid time ``k * period`` (absolute multiples of the period),
  the same closest-within-tolerance rule for every topic.
* Stamps: ``header.stamp``; topics declared ``stamp: arrival`` (the header-less
  ``std_msgs/Float64``, ``Float64MultiArray``) take the ``stamp_ns`` given to ``push``: the bag's
  log time offline, the node clock at receipt live (as message_filters' ``allow_headerless``).
* A gap of more than ``episode_gap`` between consecutive steps starts a new episode.  A step
  that cannot be built (a needed topic had no valid message within tolerance, or the trigger
  message itself was malformed) is dropped and counted, and the next step starts a new
  *segment* (``Step.new_episode`` is True): a transition is never built across a missing step.
  Offline that splits the trajectory; online the filter resets.
* Missed steps: a trigger interval of 1.5 or more times the running median interval (period
  mode: grid times with no message of any topic near them) counts the steps that should have
  been there in ``missed_steps`` and starts a segment.
* Stray stamps: a message stamped more than ``episode_gap`` from the newest stamp seen waits
  aside.  It starts a new time base (a new episode forward; a restart of the assembler
  backward, e.g. a bag replayed again under ``use_sim_time``) only when the trigger and another
  topic agree on it (one topic only: two of its messages); if time goes on at the old base
  instead it is counted ``stamp_jump`` and dropped, like a negative stamp.  So one message from
  a publisher with a stale clock is skipped, and it takes the trigger itself to restart.
* Actions from set-points (``setpoint: true``): ``a_t = value(t+1) - value(t)`` (angles
  wrapped to (-pi, pi]).  Step t is therefore complete only when step t+1 is: it comes out one
  step later than with a command topic, live as offline.  The last step of a segment comes out
  when the segment ends (the next step is missing, an episode gap, ``flush``/``expire``) with
  those actions 0 and ``Step.action_known`` False; offline its action is not used.

Malformed messages are counted by reason in :attr:`Assembler.skipped` and skipped, never raised:
``missing_joint``, ``wrong_size`` (``len(position) != len(name)``, an array ``index`` beyond the
data), ``non_finite`` (NaN/inf in a value that is used), ``out_of_order`` (stamp not after the
topic's previous stamp), ``zero_stamp`` (header stamp 0: the publisher did not stamp),
``stamp_jump`` (negative, or stray as above), ``bad_quaternion`` (zero norm),
``bad_message`` (attributes missing: wrong type).

Angles (``roll``/``pitch``/``yaw`` of a pose) with ``unwrap: true`` are unwrapped within a
segment (each value is taken within pi of the previous one); the first value of a segment is in
(-pi, pi].

Labels (``labels:`` of the spec, ground truth from the simulator): the i-th label message of an
episode labels transition i of that episode.  A label belongs to the latest episode whose first
step was logged at or before the label's log time.
"""
from .core import MESSAGE_REASONS, Assembler, Step
from .offline import (BagResult, Episode, assemble_messages, load_bag, trajectories_from_bag,
                      trajectories_from_bags)
from .readers import stamp_of

__all__ = [
    'Assembler', 'BagResult', 'Episode', 'MESSAGE_REASONS', 'Step', 'assemble_messages',
    'load_bag', 'trajectories_from_bag', 'trajectories_from_bags', 'stamp_of',
]
