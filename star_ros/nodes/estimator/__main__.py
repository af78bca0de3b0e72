"""``python -m star_ros.nodes.estimator``: the ``estimator`` executable."""
import sys

from .node import main

sys.exit(main())
