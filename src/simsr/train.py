"""Entry point: compose the config, build env -> collector -> buffer -> dataset -> agent, fit.

    python -m simsr.train experiment=finger_spin seed=3 agent.batch_size=256
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import hydra
import lightning as L
import torch
from hydra.core.hydra_config import HydraConfig
from lightning.pytorch.loggers import TensorBoardLogger
from omegaconf import DictConfig, OmegaConf
from torch.utils.data import DataLoader

from simsr.agent import SimSRAgent
from simsr.callbacks import Collector, Evaluator, FrameProgressBar
from simsr.data import ReplayBuffer, ReplayDataset
from simsr.envs import make_env
from simsr.errors import SimSRError

CONFIG_DIR = str(Path(__file__).resolve().parents[2] / "conf")

# The agent draws its batch inside training_step (see SimSRAgent.training_step) on purpose.
warnings.filterwarnings("ignore", message=".*dataloader_iter.*")
warnings.filterwarnings("ignore", message=".*isinstance\\(treespec, LeafSpec\\).*")


def build_env(env_cfg: DictConfig, seed: int):
    return make_env(seed=seed, **OmegaConf.to_container(env_cfg, resolve=True))


def train(cfg: DictConfig, run_dir: Path) -> L.Trainer:
    t = cfg.trainer
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    if t.num_threads:
        torch.set_num_threads(t.num_threads)

    train_env = build_env(cfg.env, cfg.seed)
    eval_env = build_env(cfg.env, cfg.seed + t.eval_seed_offset)
    buffer = ReplayBuffer(
        capacity=t.replay_capacity,
        frame_shape=train_env.frame_shape,
        frame_dtype=train_env.obs_dtype,
        frame_stack=train_env.frame_stack,
        action_dim=train_env.action_dim,
        seed=cfg.seed,
    )
    loader = DataLoader(ReplayDataset(buffer, cfg.agent.batch_size), batch_size=None, num_workers=0)
    agent = SimSRAgent(train_env.obs_shape, train_env.action_dim, cfg.agent)

    collector = Collector(train_env, buffer, t.total_frames, t.seed_steps, t.log_every_updates, cfg.seed)
    evaluator = Evaluator(eval_env, collector, t.eval_every_frames, t.eval_episodes, run_dir,
                          at_start=t.eval_at_start, video=t.eval_video)
    callbacks = [evaluator, collector]  # the evaluator first: frame 0 is evaluated before seeding
    if t.progress_bar:
        callbacks.append(FrameProgressBar(collector, evaluator))

    trainer = L.Trainer(
        accelerator=t.accelerator,
        devices=t.devices,
        max_epochs=1,  # one endless epoch over the streaming dataset; the collector stops it
        logger=TensorBoardLogger(save_dir=str(run_dir), name="tb", version=""),
        callbacks=callbacks,
        enable_checkpointing=False,
        enable_progress_bar=bool(t.progress_bar),
        enable_model_summary=False,
        num_sanity_val_steps=0,
        log_every_n_steps=t.log_every_updates,
    )
    trainer.fit(agent, loader)
    return trainer


@hydra.main(config_path=CONFIG_DIR, config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        train(cfg, run_dir)
    except SimSRError as err:
        print(f"simsr: error: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
