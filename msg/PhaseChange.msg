# Published on `phase/change` when the most likely phase of the last transition changes, and at
# the first transition of every episode (previous = -1).  What a controller that switches its
# mode with the phase subscribes to; the full estimate stays on `phase`.

# stamp: the stamp of the model step at which the change was seen (as PhaseEstimate.header).
# frame_id: the task name of the spec.
std_msgs/Header header

# Most likely phase before the change (0-based index; -1 at the start of an episode) and after.
int32 previous
int32 current

# Names of `previous` ('' when -1) and `current`.
string previous_name
string current_name

# Posterior probability of `current` at this step (unitless, in [0, 1]).
float64 probability

# Episode and step of the change (as in PhaseEstimate).
uint64 episode
uint64 step
