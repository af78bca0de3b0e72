"""What every star_ros node shares: the parameter table, message types and QoS, the spin loop.

Parameters are declared from ONE table per node (:class:`Param` rows, ``params``): the same
table declares them in rclpy (type, default, description, read-only), prints ``--help``,
writes ``config/<node>.yaml`` (``--write-config``) and the parameter reference tables
(``--markdown``), and a test checks that the committed files match it.  ``spin`` runs a node
(:func:`run_node`), ``command`` is a node's ``main`` (:func:`node_main`), ``messages`` imports
message classes by type name and makes the input and output QoS, ``phases`` names the phases,
``errors`` is the one-line :class:`StartupError`.
"""
from .command import node_main, split_ros_args, wants_help
from .errors import StartupError, one_line
from .messages import import_msg, input_qos, output_qos
from .params import Param, declare_parameters, render_help, render_markdown, render_yaml
from .phases import checked_phase_names, default_phase_names
from .spin import run_node

__all__ = ['Param', 'StartupError', 'checked_phase_names', 'declare_parameters',
           'default_phase_names', 'import_msg', 'input_qos', 'node_main', 'one_line',
           'output_qos', 'render_help', 'render_markdown', 'render_yaml', 'run_node',
           'split_ros_args', 'wants_help']
