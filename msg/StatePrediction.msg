# The estimator's one-step prediction of the next model state, published on `predicted_state`.
#
# E[s_{k+1} | s_0..s_k, a_0..a_k] under the phase mixture weighted by PhaseEstimate.prior.

# stamp: the stamp of step k, whose action the prediction uses (the prediction is for step k+1).
# frame_id: the task name of the spec.
std_msgs/Header header

# Names of the n state dimensions, from the task spec; units are those of the state dimensions
# (m, rad, N, N m as the spec's fields give them).
string[] state_names

# Predicted mean, n values, in the units of the state dimensions.
float64[] mean

# Predicted covariance of s_{k+1} (phase mixture), n x n row-major, in the squared units of the
# state dimensions.  Empty when the estimator's publish_covariance parameter is false.
float64[] covariance

# Episode and step k of the prediction's source (as in PhaseEstimate).
uint64 episode
uint64 step
