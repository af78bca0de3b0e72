"""Models for the control tests, trained from simulator bags as star_ros/demo/pipeline.py does."""
from pathlib import Path

from star_ros.assembler import trajectories_from_bags
from star_ros.demo.pipeline import DemoConfig, Progress, fit_star_and_arhmm, simulate
from star_ros.model import save_model
from star_ros.taskspec import load_task_spec


def train_models(out: Path, task: str, n_train: int, restarts: int = 2, seed: int = 0) -> dict:
    """{'star': path, 'arhmm': path} of models fitted to ``n_train`` exploration episodes."""
    spec = load_task_spec(task)
    progress = Progress(enabled=False)
    bags = simulate(Path(out) / 'bags', task, n_train, seed, 'sqlite3', progress)
    episodes = trajectories_from_bags(bags, spec)
    cfg = DemoConfig.quick(restarts=restarts, seed=seed)
    star, arhmm = fit_star_and_arhmm(spec, episodes, 3, cfg, progress, spec.model.get('phase_names'))
    paths = {}
    for kind, model in (('star', star), ('arhmm', arhmm)):
        paths[kind] = Path(out) / f'{task}_{kind}.npz'
        save_model(paths[kind], model, metadata={'task_spec': spec.raw})
    return paths
