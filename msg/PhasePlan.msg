# A phase-aware model-predictive controller's plan, published by `controller` on `plan` at
# every replanning step.  H = horizon (model steps), K = phases, n = state, m = action sizes.

# stamp: the stamp of the model step the plan starts from.  frame_id: the task name.
std_msgs/Header header

string[] phase_names      # K names
string[] state_names      # n names (units: those of the spec's state dimensions)
string[] action_names     # m names (units: those of the spec's action dimensions)
uint32 horizon            # H, model steps

# Planned actions a_k..a_{k+H-1}, H x m row-major; the first row is the command sent.
float64[] actions

# Predicted phase probabilities of transitions k..k+H-1 along the plan, H x K row-major.
float64[] phase_probabilities

# Predicted state means s_{k+1}..s_{k+H} along the plan (phase mixture), H x n row-major.
float64[] state_means

# Expected cost of the plan (unitless, the controller's objective) and the expected number of
# phase-constraint violations along it.
float64 cost
float64 expected_violations
