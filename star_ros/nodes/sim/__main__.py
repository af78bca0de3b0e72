"""``python -m star_ros.nodes.sim``: the ``sim`` executable."""
import sys

from .command import main

sys.exit(main())
