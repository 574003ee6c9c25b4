"""``export --format hf``: Parquet shards that ``datasets.load_dataset(DIR, "high")`` loads, typed as the
Hub expects, and a dataset card whose YAML the Hub (and ``huggingface_hub.DatasetCard``) reads.

Views are ``Image`` features (PNG, lossless); ``skill``, ``policy_skill``, ``history``, ``distortion``,
``level`` and ``split`` are ``ClassLabel``s; the file's ``val`` split is ``validation``. Each row also
carries its reference's views (``reference.images.<view>``; a reference row carries itself), so a
full-reference method needs no join. Written with the ``datasets`` library itself
(``Dataset.from_generator`` then ``to_parquet``), one row at a time.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

from myrmb_data import __version__
from myrmb_data.core.errors import MyRMBError
from myrmb_data.distortions import MAX_LEVEL, table_markdown
from myrmb_data.exports import BLOCK, png_bytes
from myrmb_data.exports.card import CITATION, LICENSE, fields_markdown
from myrmb_data.store import DISTORTION_NONE, SPLITS, DatasetFile, fields
from myrmb_data.store.dataset import REFERENCE_PREFIX, key_name
from myrmb_data.tasks import SKILLS, TASKS, task_spec
from myrmb_data.tasks.heads import Categorical

SHARD_ROWS = 2000  # rows per Parquet file (about 400 MB of PNG views and references for the high level)
HF_SPLITS = {"train": "train", "val": "validation", "test": "test"}  # file split -> the Hub's name
LEVEL_NAMES = ("reference", *(str(i) for i in range(1, MAX_LEVEL + 1)))
HISTORY_NAMES = ("padding", *SKILLS)  # history token k + 1 is skill k


def class_names(task: str, path: str, types: tuple[str, ...]) -> tuple[str, ...] | None:
    """The ``ClassLabel`` names of a categorical field of ``task``, or None for every other field."""
    spec = task_spec(task)
    head = spec.head
    label = (
        {spec.label: head.classes, head.choice_field: head.classes} if isinstance(head, Categorical) else {}
    )
    return {
        **label,
        "history": HISTORY_NAMES,
        "level": LEVEL_NAMES,
        "distortion": (DISTORTION_NONE, *types),
        "split": tuple(HF_SPLITS.values()),
    }.get(path)


def hf_features(task: str, params: tuple[str, ...], types: tuple[str, ...], judges: int = 1):
    """The ``datasets.Features`` of a task's rows: views (and their references) as ``Image``,
    categories as ``ClassLabel``, every other field by its dtype."""
    import datasets as ds

    out = {}
    for p, fld in fields(task, params, judges):
        if p.startswith("images/"):
            out[key_name(p)] = ds.Image()
            continue
        names = class_names(task, p, types)
        kind = {"S": "string", "b": "bool"}.get(fld.dtype.kind, fld.dtype.name)
        value = ds.ClassLabel(names=list(names)) if names else ds.Value(kind)
        listing = getattr(ds, "List", None) or ds.Sequence  # datasets 4 renamed Sequence to List
        out[key_name(p)] = listing(value, length=fld.shape[0]) if fld.shape else value
    for v in task_spec(task).views:
        out[REFERENCE_PREFIX + key_name(f"images/{v}")] = ds.Image()
    return ds.Features(out)


def _examples(path: str, task: str, split: str) -> Iterator[dict]:
    with DatasetFile(path) as f:
        names = f.fields(task)
        views = [p for p in names if p.startswith("images/")]
        by_ref = f.reference_rows(task)
        ref_cache: tuple[int, dict] = (-1, {})  # rows come grouped by reference: keep only the last
        for block in f.blocks(task, names, f.rows(task, split), BLOCK):
            for i in range(len(block[names[0]])):
                row = {}
                for p in names:
                    v = block[p][i]
                    if p.startswith("images/"):
                        row[key_name(p)] = {"bytes": png_bytes(v), "path": None}
                    elif p == "split":
                        row["split"] = HF_SPLITS[str(v)]
                    else:
                        row[key_name(p)] = v.tolist() if hasattr(v, "tolist") else v
                ref = int(block["ref_id"][i])
                if ref_cache[0] != ref:
                    ref_row = by_ref[ref]
                    ref_cache = (ref, {p: png_bytes(f.image(task, p, ref_row)) for p in views})
                for p in views:
                    row[REFERENCE_PREFIX + key_name(p)] = {"bytes": ref_cache[1][p], "path": None}
                yield row


def write(f: DatasetFile, out: Path, progress=None) -> dict:
    import datasets as ds

    counts: dict = {}
    configs, infos = [], {}
    cache = out / ".cache"
    for task in TASKS:
        counts[task] = {}
        files, splits_info = [], {}
        splits = f.index(task)["split"].to_numpy()
        features = hf_features(task, f.params, f.types, f.judges)
        for split in SPLITS:
            n = int((splits == split).sum())
            counts[task][split] = n
            if not n:
                continue
            try:
                data = ds.Dataset.from_generator(
                    _examples,
                    gen_kwargs={"path": str(f.path), "task": task, "split": split},
                    features=features,
                    cache_dir=str(cache),
                    keep_in_memory=False,
                )
            except ds.exceptions.DatasetGenerationError as exc:
                # our reader's one line (a damaged chunk), or the disk's (full, read-only)
                if isinstance(exc.__cause__, (MyRMBError, OSError)):
                    raise exc.__cause__ from None
                raise
            (out / task).mkdir(exist_ok=True)
            shards = -(-n // SHARD_ROWS)
            name = HF_SPLITS[split]
            size = 0
            for i in range(shards):
                part = out / task / f"{name}-{i:05d}-of-{shards:05d}.parquet"
                data.shard(shards, i, contiguous=True).to_parquet(str(part))
                size += part.stat().st_size
            files.append({"split": name, "path": f"{task}/{name}-*.parquet"})
            splits_info[name] = ds.SplitInfo(name=name, num_examples=n, num_bytes=size)
            if progress:
                progress(n)
        configs.append(
            {
                "config_name": task,
                "data_files": files,
                **({"default": True} if task == next(iter(TASKS)) else {}),
            }
        )
        infos[task] = ds.DatasetInfo(features=features, splits=ds.SplitDict(splits_info), config_name=task)
    shutil.rmtree(cache, ignore_errors=True)
    (out / "README.md").write_text(card(f, configs, infos, counts))
    return counts


# the export card's prose; ``card`` fills it from the build and the code's own tables
CARD_BODY = """
# MyRMB

An image-quality dataset for robot imitation learning, after Wang et al., *Distortion-Resilient Robotic
Imitation Learning for Autonomous Cable Routing*. Each row is a multi-view observation of a
cable-routing robot, clean (a reference, `level` = `reference`) or distorted by one of
{n_types} types at one of {max_level} levels, with a quality label: `ed` is the Euclidean distance
between the embeddings a frozen reference policy (the *judge*) gives the reference and this row, `q` the
same normalised to [0, 1] over the task (1 = the judge sees no change).

Exported by `myrmb export --format hf` (toolkit {version}) from the build with content digest
`{digest}`.

```python
from datasets import load_dataset
high = load_dataset(PATH, "high")        # or "low"; splits train, validation, test
row = high["test"][0]                    # row["images.side"], row["reference.images.side"], row["q"]
```

Splits are by reference (every distorted version of a reference is in its split):

| config | train | validation | test |
| --- | --- | --- | --- |
{rows}

## Fields

Every row also has `reference.images.<view>`, the clean reference's view (for full-reference IQA).
Columns are the file's fields with `/` written `.`:

{fields}

## Distortions

{distortions}

## License and citation

Released under the MIT license (data built from Luo et al.'s recordings keeps that release's terms).

```bibtex
{citation}
```

`datasets` caches a local folder under its name: after exporting another build into a folder of the
same name, load with `download_mode="force_redownload"` (or another `cache_dir`).
"""


def _size_category(n: int) -> str:
    for bound, name in (
        (1_000, "n<1K"),
        (10_000, "1K<n<10K"),
        (100_000, "10K<n<100K"),
        (1_000_000, "100K<n<1M"),
    ):
        if n < bound:
            return name
    return "1M<n<10M"


def card(f: DatasetFile, configs: list[dict], infos: dict, counts: dict) -> str:
    """The export's ``README.md``: the Hub's YAML metadata (made by ``huggingface_hub`` and ``datasets``
    from the features and splits) and the card's prose."""
    from datasets.info import DatasetInfosDict
    from huggingface_hub import DatasetCard, DatasetCardData

    data = DatasetCardData(
        pretty_name="MyRMB",
        license=LICENSE,
        task_categories=["image-classification", "robotics"],
        tags=["image-quality-assessment", "imitation-learning", "cable-routing", "robotics"],
        size_categories=[_size_category(sum(sum(c.values()) for c in counts.values()))],
        configs=configs,
    )
    DatasetInfosDict(infos).to_dataset_card_data(data)
    rows = "\n".join(
        f"| {t} | " + " | ".join(str(counts[t].get(s, 0)) for s in SPLITS) + " |" for t in counts
    )
    body = CARD_BODY.format(
        n_types=len(f.types),
        max_level=MAX_LEVEL,
        version=__version__,
        digest=f.digest,
        rows=rows,
        fields=fields_markdown(),
        distortions=table_markdown(),
        citation=CITATION,
    )
    return str(DatasetCard(f"---\n{data.to_yaml()}\n---\n{body}"))
