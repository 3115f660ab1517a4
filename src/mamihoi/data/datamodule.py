"""``HOIDataModule``: FullBodyManipulation (or synthetic data in the same format) as Lightning dataloaders.

``prepare_data`` (rank 0 only) validates the whole dataset, then builds every cache that is missing or stale:
windows of each split (features, canonical transforms, BPS), min-max statistics of the training windows and text
embeddings; SDF grids are cached by :class:`~mamihoi.data.objects.ObjectLibrary`. ``setup`` only loads caches.
Cache entries are keyed by the input files' sizes and mtimes, the settings and the code version, so changing
any of them rebuilds exactly what depends on it. They live in ``cache_dir`` (default ``root/.mamihoi_cache``).
"""

from __future__ import annotations

import hashlib
import logging
import time
import warnings
from pathlib import Path
from typing import Any, Literal

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Sampler

from mamihoi._options import refuse_mixed
from mamihoi.data.bps import basis_points, load_basis
from mamihoi.data.cache import KeyedCache, cache_key, fingerprint_files
from mamihoi.data.dataset import HOIWindowDataset, SplitArrays, WindowGeometry, build_split, collate_hoi
from mamihoi.data.fullbody import FullBodyData, ReaderConfig, input_files, read_fullbody
from mamihoi.data.objects import ObjectLibrary
from mamihoi.data.options import (
    FLAT_NAMES, GROUPS, BPSOptions, ReaderOptions, SDFOptions, TextOptions, WindowOptions, as_group, flat_message,
    group_dicts, groups_from_flat, upgrade_settings,
)
from mamihoi.format.representation import MinMaxStats, Representation
from mamihoi.data.sdf_grid import ReferencePose
from mamihoi.data.windows import WindowConfig, window_stats

__all__ = ["HOIDataModule"]

logger = logging.getLogger(__name__)
_SPLITS = ("train", "val", "test")


class EpochSampler(Sampler):
    """Training order and random reference-frame draws, from ``(seed, epoch)`` alone.

    Each epoch yields a fresh permutation (``shuffle``) or ``0..size-1``; with ``frame_draws`` every item is a
    ``(window, draw)`` pair whose ``draw`` picks the window's random reference frame (see
    :class:`~mamihoi.data.dataset.HOIWindowDataset`). Lightning calls ``set_epoch`` before every epoch, so a run
    resumed from a checkpoint sees exactly the order and frames an uninterrupted run would (a generator seeded once
    would restart from epoch 0's). Under DDP Lightning wraps it in a distributed sampler, which splits the items.
    """

    def __init__(self, size: int, *, seed: int = 0, shuffle: bool = True, frame_draws: bool = False) -> None:
        self.size, self.seed, self.epoch, self.shuffle, self.frame_draws = size, seed, 0, shuffle, frame_draws

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __iter__(self):
        generator = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        order = torch.randperm(self.size, generator=generator) if self.shuffle else torch.arange(self.size)
        if not self.frame_draws:
            return iter(order.tolist())
        draws = torch.randint(0, 2 ** 62, (self.size,), generator=generator)
        return iter(zip(order.tolist(), draws.tolist()))

    def __len__(self) -> int:
        return self.size


EpochShuffleSampler = EpochSampler  # the earlier name


class HOIDataModule(L.LightningDataModule):
    """Windows of FullBodyManipulation as batches (the ``HOIBatch`` table of ``docs/internals.md``).

    Args:
        root: dataset folder (the layout of ``mamihoi.data.fullbody``).
        reader: which sequences are read (:class:`~mamihoi.data.options.ReaderOptions`: splits, skipped objects).
        windows: how sequences are cut (:class:`~mamihoi.data.options.WindowOptions`: length, stride, waypoints).
        text: the frozen text encoder (:class:`~mamihoi.data.options.TextOptions`: model, weights).
        bps: the basis point set (:class:`~mamihoi.data.options.BPSOptions`: target, reference frame, basis).
        sdf: the SDF grids (:class:`~mamihoi.data.options.SDFOptions`: grid size, shipped grids).
        batch_size: training batch size.
        eval_batch_size: batch size of validation, test, predict. Default ``batch_size``.
        num_workers: dataloader worker processes.
        pin_memory: pin batches in page-locked memory. For GPU training.
        body_model_folder: folder holding ``smplx/SMPLX_*.npz`` (optional); only passed through to consumers
            (``datamodule.body_model_folder``): the data themselves never need a body model.
        cache_dir: cache folder. Default ``root/.mamihoi_cache``.
        val_split: ``"test"`` (validate on the test windows, as the reference does), ``"holdout"`` (hold out
            ``val_fraction`` of the training sequences, chosen with ``seed``) or ``"none"``.
        val_fraction: held-out fraction of training sequences. With ``val_split="holdout"``.
        shuffle: shuffle the training windows. With a generator seeded by ``seed``.
        drop_last: drop the last incomplete training batch.
        seed: seed of holdout and shuffle. It picks the held-out sequences and the training order.
        flat: the flat keywords of earlier releases (``window``, ``text_pretrained``, ``bps_frame``...),
            translated onto the groups with a ``DeprecationWarning``
            (:data:`~mamihoi.data.options.FLAT_NAMES`); giving one with its group is an error.
    """

    def __init__(
        self,
        root: str | Path,
        *,
        reader: ReaderOptions = ReaderOptions(),
        windows: WindowOptions = WindowOptions(),
        text: TextOptions = TextOptions(),
        bps: BPSOptions = BPSOptions(),
        sdf: SDFOptions = SDFOptions(),
        batch_size: int = 32,
        eval_batch_size: int | None = None,
        num_workers: int = 0,
        pin_memory: bool = False,
        body_model_folder: str | Path | None = None,
        cache_dir: str | Path | None = None,
        val_split: Literal["test", "holdout", "none"] = "test",
        val_fraction: float = 0.1,
        shuffle: bool = True,
        drop_last: bool = False,
        seed: int = 0,
        **flat: Any,
    ) -> None:
        super().__init__()
        given = {"reader": reader, "windows": windows, "text": text, "bps": bps, "sdf": sdf}
        groups = {name: as_group(name, value) for name, value in given.items()}
        if flat:
            defaults = HOIDataModule.__init__.__kwdefaults__  # a group given is not its default object
            refuse_mixed("HOIDataModule", list(flat), given, defaults, FLAT_NAMES, GROUPS)
            groups = groups_from_flat(flat, groups)
            warnings.warn(flat_message(flat), DeprecationWarning, stacklevel=2)
        if val_split not in ("test", "holdout", "none"):
            raise ValueError(f"val_split must be 'test', 'holdout' or 'none', got {val_split!r}")
        if val_split == "holdout" and not 0 < val_fraction < 1:
            raise ValueError(f"val_fraction must be in (0, 1) with val_split='holdout', got {val_fraction}")
        if batch_size < 1 or (eval_batch_size is not None and eval_batch_size < 1):
            raise ValueError(f"batch sizes must be >= 1, got {batch_size}, {eval_batch_size}")
        self.options: dict[str, Any] = groups
        paths = {"root": root, "cache_dir": cache_dir, "body_model_folder": body_model_folder}
        self.save_hyperparameters({  # plain values, so checkpoints load with weights_only
            **{k: None if v is None else str(v) for k, v in paths.items()}, "batch_size": batch_size,
            "eval_batch_size": eval_batch_size, "num_workers": num_workers, "pin_memory": pin_memory,
            "val_split": val_split, "val_fraction": val_fraction, "shuffle": shuffle, "drop_last": drop_last,
            "seed": seed, **group_dicts(groups)})
        r, w, t, b, g = (groups[name] for name in GROUPS)
        self.root = Path(root).expanduser()
        self.window_config = WindowConfig(window=w.length, stride=w.stride, min_length=w.min_length,
                                          tail_windows=w.tail_windows, waypoint_frames=tuple(w.waypoint_frames),
                                          full_test_windows=w.full_test_windows, heading=w.canonical_heading)
        self.reader_config = ReaderConfig(train_subjects=tuple(r.train_subjects), test_subjects=tuple(r.test_subjects),
                                          skip_objects=tuple(r.skip_objects), min_length=w.min_length,
                                          scale_tolerance=r.scale_tolerance, missing_text=r.missing_text)
        self.cache_dir = Path(cache_dir).expanduser() if cache_dir is not None else self.root / ".mamihoi_cache"
        self.cache = KeyedCache(self.cache_dir)
        self.body_model_folder = Path(body_model_folder).expanduser() if body_model_folder is not None else None
        if self.body_model_folder is not None and not self.body_model_folder.is_dir():
            raise FileNotFoundError(f"body_model_folder {self.body_model_folder} does not exist (it should hold "
                                    f"smplx/SMPLX_NEUTRAL.npz etc.; leave it None to work without SMPL-X)")
        self.batch_size, self.eval_batch_size = batch_size, eval_batch_size or batch_size
        self.num_workers, self.pin_memory, self.shuffle, self.drop_last = num_workers, pin_memory, shuffle, drop_last
        self.val_split, self.val_fraction, self.seed = val_split, val_fraction, seed
        self.text_settings = {"model_name": t.model_name, "pretrained": t.pretrained,
                              "normalize": t.normalise}  # the cache key's name, unchanged
        self.text_device, self.sdf_grid_dim, self.bps_workers = t.device, g.grid_dim, b.workers
        self.use_shipped_sdf = g.use_shipped
        self.bps_target, self.bps_surface_samples, self.bps_frame = b.target, b.surface_samples, b.frame
        self.bps_basis = load_basis(b.basis) if b.basis is not None else basis_points()
        self.eval_frame_seed = b.eval_frame_seed
        self._geometry: WindowGeometry | None = None
        self.representation: Representation | None = None
        self.object_library: ObjectLibrary | None = None
        self.datasets: dict[str, HOIWindowDataset] = {}
        self._files_fingerprint: list | None = None  # computed once per prepare_data / setup call

    @classmethod
    def load_from_checkpoint(cls, checkpoint_path: str | Path, map_location: Any = None, hparams_file: Any = None,
                             **kwargs: Any) -> HOIDataModule:
        """The datamodule a checkpoint's ``datamodule_hyper_parameters`` describe, flat (earlier releases) or
        grouped (:func:`~mamihoi.data.options.upgrade_settings`), with its normalisation statistics; ``kwargs``
        replace stored settings (``root=``, ``windows=``...). ``hparams_file`` is not supported."""
        if hparams_file is not None:
            raise TypeError("HOIDataModule.load_from_checkpoint: hparams_file is not supported; pass settings as "
                            "keyword arguments")
        payload = torch.load(checkpoint_path, map_location=map_location or "cpu",
                             weights_only=kwargs.pop("weights_only", True))
        datamodule = cls(**{**upgrade_settings(payload.get(cls.CHECKPOINT_HYPER_PARAMS_KEY) or {}), **kwargs})
        if cls.__qualname__ in payload:
            datamodule.load_state_dict(payload[cls.__qualname__])
        return datamodule

    # ------------------------------------------------------------------------------------------ cache keys
    def _check_root(self) -> None:
        if not self.root.is_dir() or not any(self.root.iterdir()):
            raise FileNotFoundError(
                f"HOIDataModule: dataset root {self.root} is missing or empty. Download FullBodyManipulation "
                f"(docs/tutorials/train-fullbody.md), create synthetic data with `python -m mamihoi.synthetic --root "
                f"{self.root} --sequences 64` (or mamihoi.synthetic.generate_dataset)."
            )

    def _key_parts(self, entry: str) -> dict:
        """What cache entry ``entry`` (meta, train, val, test, stats, text-<split>) depends on."""
        if self._files_fingerprint is None:
            self._files_fingerprint = fingerprint_files(input_files(self.root), self.root)
        base = {
            "files": self._files_fingerprint,
            "reader": vars(self.reader_config), "window": vars(self.window_config),
            "holdout": [self.val_split == "holdout", self.val_fraction, self.seed],
            "bps": [self.bps_target, self.bps_surface_samples if self.bps_target == "surface" else None,
                    self.bps_frame, self.eval_frame_seed,
                    hashlib.sha256(self.bps_basis.double().numpy().tobytes()).hexdigest()[:16]],
        }
        if entry.startswith("text-"):
            return {"windows": cache_key(self._key_parts(entry[5:])), "text": self._text_identity()}
        if entry == "stats":
            return {"windows": cache_key(self._key_parts("train"))}
        return {**base, "entry": entry}

    def _text_identity(self) -> dict:
        settings = dict(self.text_settings)
        path = Path(str(settings["pretrained"])).expanduser() if settings["pretrained"] else None
        if path is not None and path.is_file():
            settings["pretrained_file"] = fingerprint_files([path])
        return settings

    def _entries(self) -> list[str]:
        splits = ["train", "test"] + (["val"] if self.val_split == "holdout" else [])
        return ["meta", *splits, "stats", *(f"text-{s}" for s in splits)]

    # -------------------------------------------------------------------------------------------- building
    def prepare_data(self) -> None:
        """Validate the dataset and build the missing or stale caches."""
        self._check_root()
        self._files_fingerprint = None
        missing = [e for e in self._entries() if not self.cache.exists(e, self._key_parts(e))]
        if not missing:
            return
        clock = time.perf_counter()
        data = read_fullbody(self.root, config=self.reader_config)  # validates everything before any build
        logger.info("read and validated %s in %.1f s", self.root, time.perf_counter() - clock)
        records = self._split_records(data)
        if not records["train"] or not records["test"]:
            raise ValueError(f"HOIDataModule: {self.root} has {len(records['train'])} training and "
                             f"{len(records['test'])} test sequences; both splits need at least one")
        names = data.object_names
        poses = {n: {"rotation": torch.from_numpy(p.rotation), "scale": p.scale, "seq_name": p.seq_name}
                 for n, p in data.reference_poses.items() if n in names}
        meta, _ = self.cache.get_or_build("meta", self._key_parts("meta"),
                                          lambda: {"object_names": names, "reference_poses": poses})
        clock = time.perf_counter()
        library = self._library(meta)
        logger.info("loaded %d objects (meshes, SDF grids) in %.1f s", len(names), time.perf_counter() - clock)
        built: dict[str, SplitArrays] = {}
        for split in [s for s in ("train", "val", "test") if s in missing or f"text-{s}" in missing]:
            payload, _ = self.cache.get_or_build(split, self._key_parts(split), lambda s=split: build_split(
                records[s], library, self.window_config, train=s == "train", bps_workers=self.bps_workers,
                basis=self.bps_basis, bps_target=self.bps_target, surface_samples=self.bps_surface_samples,
                bps_frame=self.bps_frame, seed=self.eval_frame_seed,
            ).to_payload())
            built[split] = SplitArrays.from_payload(payload)
            logger.info("%s windows: %d, ready in %.1f s", split, len(built[split]), time.perf_counter() - clock)
            clock = time.perf_counter()
        if "stats" in missing:
            train = built["train"] if "train" in built else self._load_split("train")
            self.cache.get_or_build("stats", self._key_parts("stats"), lambda: window_stats(
                train.frames, train.windows, window=self.window_config.window).to_dict())
        encoder = None
        for split, arrays in built.items():
            if f"text-{split}" in missing:
                encoder = self._text_encoder() if encoder is None else encoder
                self.cache.get_or_build(f"text-{split}", self._key_parts(f"text-{split}"),
                                        lambda a=arrays: encoder.encode(a.texts).float())

    def _split_records(self, data: FullBodyData) -> dict[str, list]:
        train, test = data.splits["train"], data.splits["test"]
        if self.val_split != "holdout":
            return {"train": train, "test": test, "val": []}
        rng = np.random.default_rng(self.seed)
        count = max(1, int(round(self.val_fraction * len(train))))
        if count >= len(train):
            raise ValueError(f"val_fraction={self.val_fraction} leaves no training sequence of {len(train)}")
        held = set(rng.choice(len(train), size=count, replace=False).tolist())
        return {"train": [r for i, r in enumerate(train) if i not in held],
                "val": [r for i, r in enumerate(train) if i in held], "test": test}

    def _library(self, meta: dict) -> ObjectLibrary:
        """The objects of the ``meta`` cache entry (names and reference poses)."""
        poses = {n: ReferencePose(p["rotation"].double().numpy(), float(p["scale"]), p["seq_name"])
                 for n, p in meta["reference_poses"].items()}
        return ObjectLibrary.from_root(self.root, meta["object_names"], sdf_grid_dim=self.sdf_grid_dim,
                                       cache_dir=self.cache_dir / "sdf", use_shipped_sdf=self.use_shipped_sdf,
                                       reference_poses=poses)

    def _text_encoder(self):
        from mamihoi.data.text_encoder import CLIPTextEncoder

        return CLIPTextEncoder(self.text_settings["model_name"], pretrained=self.text_settings["pretrained"],
                               cache_dir=self.cache_dir / "text", normalise=self.text_settings["normalize"],
                               device=self.text_device)

    def _load(self, entry: str):
        payload = self.cache.load(entry, cache_key(self._key_parts(entry)))
        if payload is None:
            raise RuntimeError(f"HOIDataModule: cache entry {entry!r} is missing or stale in {self.cache_dir} "
                               f"(did the data change after prepare_data?); run prepare_data() again")
        return payload

    def _load_split(self, split: str) -> SplitArrays:
        return SplitArrays.from_payload(self._load(split))

    # ------------------------------------------------------------------------------------------------ setup
    def setup(self, stage: str | None = None) -> None:
        """Load the caches needed for ``stage`` (``fit``, ``validate``, ``test``, ``predict`` or None = all)."""
        self._files_fingerprint = None
        if not self.root.is_dir() or any(not self.cache.exists(e, self._key_parts(e)) for e in self._entries()):
            self.prepare_data()  # direct use without a Trainer (generates synthetic data if asked)
        self._check_root()
        if self.object_library is None:
            self.object_library = self._library(self._load("meta"))
        if self.representation is None:
            self.representation = Representation(MinMaxStats.from_dict(self._load("stats")))
        wanted = {"fit": ["train", "val"], "validate": ["val"], "test": ["test"], "predict": ["test"],
                  None: ["train", "val", "test"]}.get(stage)
        if wanted is None:
            raise ValueError(f"setup: unknown stage {stage!r}")
        for split in wanted:
            source = self._val_source() if split == "val" else split
            if source is None or split in self.datasets:
                continue
            if self._geometry is None:
                self._geometry = WindowGeometry(self.object_library, basis=self.bps_basis, target=self.bps_target,
                                                surface_samples=self.bps_surface_samples, workers=self.bps_workers)
            self.datasets[split] = HOIWindowDataset(
                self._load_split(source), self.representation, self._load(f"text-{source}"),
                self.object_library, self.window_config, self._geometry)

    def _val_source(self) -> str | None:
        return {"test": "test", "holdout": "val", "none": None}[self.val_split]

    # ------------------------------------------------------------------------------------------ dataloaders
    def _loader(self, split: str, *, train: bool) -> DataLoader:
        if split not in self.datasets:
            self.setup({"train": "fit", "val": "validate", "test": "test"}[split])
        dataset = self.datasets[split]
        draws = dataset.split.random_frame
        sampler = (EpochSampler(len(dataset), seed=self.seed, shuffle=self.shuffle, frame_draws=draws)
                   if train and (self.shuffle or draws) else None)
        return DataLoader(
            self.datasets[split], batch_size=self.batch_size if train else self.eval_batch_size,
            sampler=sampler, drop_last=train and self.drop_last, num_workers=self.num_workers,
            collate_fn=collate_hoi, pin_memory=self.pin_memory, persistent_workers=self.num_workers > 0,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", train=True)

    def val_dataloader(self) -> DataLoader | list:
        if self.val_split == "none":
            return []
        return self._loader("val", train=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", train=False)

    def predict_dataloader(self) -> DataLoader:
        return self._loader("test", train=False)

    def state_dict(self) -> dict:
        return {"stats": self.representation.stats.to_dict()} if self.representation is not None else {}

    def load_state_dict(self, state_dict: dict) -> None:
        if "stats" in state_dict:
            stats = MinMaxStats.from_dict(state_dict["stats"])
            if self.representation is None:
                self.representation = Representation(stats)
            else:
                self.representation.set_stats(stats)
