"""Models for the control tests, trained from simulator bags as the control study trains them."""
from pathlib import Path

from star_ros.demo.control_study import ControlStudyConfig, train
from star_ros.demo.pipeline import Progress
from star_ros.model import save_model
from star_ros.taskspec import load_task_spec


def train_models(out: Path, task: str, n_train: int, restarts: int = 2, seed: int = 0) -> dict:
    """{'star': path, 'arhmm': path} of models fitted to ``n_train`` exploration episodes."""
    spec = load_task_spec(task)
    star, arhmm = train(Path(out), task, n_train, ControlStudyConfig(restarts=restarts, seed=seed),
                        Progress(enabled=False))
    paths = {}
    for kind, model in (('star', star), ('arhmm', arhmm)):
        paths[kind] = Path(out) / f'{task}_{kind}.npz'
        save_model(paths[kind], model, metadata={'task_spec': spec.raw})
    return paths
