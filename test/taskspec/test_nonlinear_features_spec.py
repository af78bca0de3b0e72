"""Task specs with nonlinear feature terms (abs, norm, project): parsing and one-line errors
naming the term."""
import copy

import numpy as np
import pytest

from ros_helpers import TINY_SPEC
from star_ros.taskspec import TaskSpecError, load_task_spec


def _with_features(*terms):
    d = copy.deepcopy(TINY_SPEC)
    d['features'] = ['bias', *terms]
    return d


def test_nonlinear_terms_load_and_compute():
    spec = load_task_spec(_with_features(
        {'norm': [['x'], ['y']]}, {'abs': 'x'}, {'abs': {'diff': ['x', 'y']}}, {'norm': ['x', 'y']},
        {'project': {'vector': ['x', 'y'], 'onto': ['y', 'x']}},
        {'project': {'vector': ['x', 'y'], 'direction': [0, 2]}}), source='spec.yaml')
    fs = spec.feature_spec()
    s = np.array([[3.0, -1.0]])
    np.testing.assert_allclose(fs.transform(s)[0],
                               [1, 4, 3, 4, np.sqrt(10), (3 * -1 + -1 * 3) / np.sqrt(10), -1],
                               rtol=1e-14)
    assert load_task_spec(spec.to_dict(), source='spec.yaml').features == spec.features


@pytest.mark.parametrize('term,message', [
    ({'norm': [['x', 'y'], ['y']]}, 'norm needs two lists of the same length, got 2 and 1'),
    ({'norm': []}, 'norm needs a list of state names'),
    ({'norm': ['x', 'zz']}, "unknown state name 'zz'"),
    ({'abs': ['x']}, r'abs takes a state name or \{diff: \[A, B\]\}'),
    ({'abs': {'diff': ['x', 'q']}}, "unknown state name 'q'"),
    ({'project': {'vector': ['x', 'y']}}, r'project needs \{vector: VECTOR, onto: VECTOR\}'),
    ({'project': {'vector': ['x'], 'onto': ['x', 'y']}},
     'project vector and onto need the same length, got 1 and 2'),
    ({'project': {'vector': ['x', 'y'], 'direction': [0, 0]}}, 'project direction has zero length'),
    ({'project': {'vector': ['x', 'y'], 'direction': [1, 'a']}},
     'project direction must be a list of 2 finite numbers'),
    ({'distance': ['x', 'y']}, 'cannot parse term'),
])
def test_errors_are_one_line_naming_the_term(term, message):
    with pytest.raises(TaskSpecError, match=r'^spec\.yaml: features\[1\]: ' + message) as exc:
        load_task_spec(_with_features(term), source='spec.yaml')
    assert '\n' not in str(exc.value)
