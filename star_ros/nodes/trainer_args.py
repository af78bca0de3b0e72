"""The trainer's arguments about the phases: ``--phases K|auto``, the candidate range, folds
and rule of ``--phases auto``, labels from a side file, and the naming rule."""
from __future__ import annotations

import argparse

from star_ros.evaluation.k_rules import CV_RESTARTS, DEFAULT_RULE, RULES

__all__ = ['add_phase_arguments', 'phases_arg']


def add_phase_arguments(ap) -> None:
    """--phases auto's range and folds, labels from a file, the naming rule."""
    ap.add_argument('--phases-range', type=int, nargs=2, default=(1, 6), metavar=('LO', 'HI'),
                    help='candidate K of --phases auto, inclusive (default 1 6: one phase, '
                         'i.e. none worth modelling, is an answer too)')
    ap.add_argument('--phases-restarts', type=int, default=CV_RESTARTS, metavar='N',
                    help='EM starts of every cross-validation fit of --phases auto, the best '
                         'kept (default %(default)s: one start leaves larger K in worse local '
                         'optima, and their held-out scores noisier)')
    ap.add_argument('--cv-folds', type=int, default=5, metavar='N',
                    help='cross-validation folds of --phases auto (default 5; at most the '
                         'number of episodes)')
    ap.add_argument('--phases-rule', choices=list(RULES), default=DEFAULT_RULE,
                    help='what --phases auto compares, each by the one-SE rule: loglik = the '
                         'held-out log-likelihood over the folds (the earlier default); forecast '
                         '= the held-out forecast error (--phases-horizon steps) over the '
                         'episodes; loglik-and-forecast = the smaller of the two K; loglik-gain '
                         '= loglik, a shortfall under 10 %% of the best K\'s gain over K = 1 '
                         'counting as none; loglik-episodes, forecast-folds, loglik-plausible '
                         '(docs/trainer.md) '
                         f'(default {DEFAULT_RULE})')
    ap.add_argument('--phases-horizon', type=int, default=10, metavar='H',
                    help='forecast horizon in steps of the forecast rules (default 10, as '
                         'evaluate)')
    ap.add_argument('--labels-file', default=None, metavar='FILE',
                    help='ground-truth phases keyed by stamp: CSV with header stamp_ns,phase or '
                         'JSON list of {stamp_ns, phase}; phase an integer or a name '
                         '(docs/trainer.md); instead of the labels topic')
    ap.add_argument('--labels-match', choices=['nearest', 'in-force'], default='nearest',
                    help='nearest: the label nearest each step stamp within the tolerance; '
                         'in-force: the latest label at or before the step (a change-point '
                         'file) (default nearest)')
    ap.add_argument('--name-phases', choices=['labels', 'neutral', 'by-order'], default=None,
                    help='labels: by majority vote of the labels (default when there are '
                         'labels); neutral: phase_0..; by-order: the spec\'s phase_names in '
                         'time order (with a warning) (default without labels: neutral)')


def phases_arg(text: str):
    if text == 'auto':
        return 'auto'
    try:
        k = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected an integer >= 1 or auto, not {text!r}') from None
    if k < 1:
        raise argparse.ArgumentTypeError(f'expected an integer >= 1 or auto, not {k}')
    return k
