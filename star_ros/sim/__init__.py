"""pybullet simulator of the paper's robot (two KUKA iiwa arms, five-finger hands) and tasks.

No rclpy here; the ROS bridge is ``star_ros.nodes.sim``.  Entry points:
``star_ros.sim.dataset.write_dataset(outdir, task, n_episodes, seed, storage='sqlite3')``,
``star_ros.sim.dataset.run_episode``, ``star_ros.sim.tasks.make_task``,
``star_ros.sim.hand.eigengrasp()``.
"""
