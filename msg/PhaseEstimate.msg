# The estimator's phase estimate for one model step k (one forward-filter step).
#
# Published on `phase` for every model step, in step order.  Never carries NaN: a step whose
# filter output is not finite is counted (diagnostics `non_finite_outputs`) and not published.

# stamp: header.stamp of the message that triggered step k (the step's stamp; sim time under
# use_sim_time), never the wall clock or the arrival time.  frame_id: the task name of the spec.
std_msgs/Header header

# Names of the K phases, in model order (index i of every array below is phase i).
string[] phase_names

# Filtered posterior of the phase of the last transition (k-1 -> k):
# p(rho_{k-1} | s_0..s_k, a_0..a_{k-1}), K values in [0, 1] summing to 1.
# Empty at the first step of an episode (step == 0): no transition has been seen yet.
float64[] posterior

# Prior of the phase of the next transition (k -> k+1), the weights of the state prediction:
# p(rho_k | s_0..s_k, a_0..a_{k-1}), K values summing to 1.  Always set.
float64[] prior

# Index of the largest value of `posterior` (0-based); -1 when `posterior` is empty.
int32 most_likely

# p(rho_{k-1} != rho_{k-2} | s_0..s_k, a_0..a_{k-1}): probability that the last transition
# switched phase (unitless, 0 at the first two steps of an episode).
float64 switch_probability

# log p(s_k | s_0..s_{k-1}, a_0..a_{k-1}) under the model, in nats (0 at step 0).
float64 log_likelihood

# Episodes started since the node started (or the model was loaded), counting from 1; a gap
# larger than the spec's episode_gap (unless it was a loss: the other inputs kept coming, the
# middleware reported lost messages, episodes are marked), ~/reset or a reload start a new one.
# Steps lost within an episode (missed, dropped, a clock stepping back) do not: the filter
# restarts from the prior and `step` starts again at 0 (counted as restarts_after_loss in
# /diagnostics).
uint64 episode

# Index of step k since the filter started from the prior: the episode's start, or the first
# step after a loss within it (0: the first state, no posterior).
uint64 step
