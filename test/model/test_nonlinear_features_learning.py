"""EM with a distance feature on data whose contact transition depends on the distance between
gripper and block, reached from any direction: the norm feature fits held-out data better
than linear features of the same differences (which cannot make a circle)."""
import numpy as np
import pytest

from star_ros.model import FeatureSpec, StarModel
from star_ros.model.inference import transition_probs

NAMES = ['gx', 'gy', 'bx', 'by']
RADIUS = 0.3


def contact_episodes(n_episodes, rng, T=30, speed=0.08):
    """Phase 0: the gripper moves toward the block (action = its velocity), the block stays;
    phase 1 (absorbing): the block moves with the gripper.  p(0 -> 1 | s) is a steep logistic
    of RADIUS - |gripper - block|; the approach comes from a uniformly random direction."""
    episodes = []
    for _ in range(n_episodes):
        angle = rng.uniform(0, 2 * np.pi)
        b = rng.normal(0, 0.5, 2)
        g = b + rng.uniform(1.0, 1.6) * np.array([np.cos(angle), np.sin(angle)])
        states, actions, phase = [np.r_[g, b]], [], 0
        push = (b - g) / np.linalg.norm(b - g)
        for t in range(T):
            if t and phase == 0:
                dist = np.linalg.norm(g - b)
                phase = int(rng.random() < 1 / (1 + np.exp(-40 * (RADIUS - dist))))
            a = speed * push + rng.normal(0, 0.01, 2)
            g = g + a + rng.normal(0, 0.003, 2)
            b = b + (a if phase else 0) + rng.normal(0, 0.003, 2)
            states.append(np.r_[g, b])
            actions.append(a)
        episodes.append((np.array(states), np.array(actions)))
    return episodes


def fit(terms, train):
    spec = FeatureSpec.from_terms(terms, NAMES)
    return StarModel(2, dynamics='b_only', features=spec, random_state=0, n_threads=1,
                     state_names=NAMES).fit(train)


@pytest.mark.slow
def test_distance_feature_recovers_a_contact_transition_from_any_direction():
    rng = np.random.default_rng(0)
    train, test = contact_episodes(150, rng), contact_episodes(150, rng)
    n_test = sum(a.shape[0] for _, a in test)
    linear = fit(['bias', {'diff': ['gx', 'bx']}, {'diff': ['gy', 'by']}], train)
    distance = fit(['bias', {'norm': [['gx', 'gy'], ['bx', 'by']]}], train)
    ll_linear = linear.log_likelihoods(test).sum() / n_test
    ll_distance = distance.log_likelihoods(test).sum() / n_test
    assert ll_distance > ll_linear + 0.05, (ll_distance, ll_linear)   # measured: +0.089
    # the fitted switch probability falls with the distance, in every direction
    p = distance.params_
    approach = int(np.argmax(distance.predict_proba([test[0]])[0][0]))   # phase at t = 0
    for angle in np.linspace(0, 2 * np.pi, 8, endpoint=False):
        u = np.array([np.cos(angle), np.sin(angle)])
        near, far = [np.r_[r * u, 0.0, 0.0] for r in (0.1, 0.8)]
        T = transition_probs(p, np.array([near, far]))
        assert T[0, approach, 1 - approach] > 0.5 > T[1, approach, 1 - approach]
