"""End-to-end reproduction of the paper's experiments on the built-in simulator.

``python -m star_ros.demo --out report`` (``make demo``) runs it; see pipeline.py.
"""
