"""Evaluating phase models as a user does: ground truth from a side file (``labels_file``),
bags -> labelled episodes (``episodes``), K by a declared rule (``choose_k``: the
cross-validated scores of ``k_scores``, the one-SE rules of ``k_rules``), names and
descriptions of the phases (``phases``), held-out scores (``scoring``) and their figure
(``plot``).  No rclpy; the executables are ``trainer`` and ``evaluate`` (star_ros.nodes).
"""
