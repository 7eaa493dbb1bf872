"""Recognition evaluation (the paper's Tables I and II): is a labelled rectangle graspable?

- `load_rectangles(folder)`: features and labels of every ground-truth rectangle of a Cornell-layout dataset (the
  expensive part, done once; `save_rectangles` / `load_rectangle_cache` keep it on disk between runs).
- `split_validation(...)`: a separate validation set of whole images (whole objects for the object-wise protocol)
  taken out before the cross-validation, as the paper's "separate set of 300 grasps not used in any of the
  cross-validation splits"; it chooses the hyper-parameters (here the number of fine-tuning epochs, per fold).
- `cross_validate(...)`: k-fold CV, image-wise or object-wise (core/splits.py), one large network per fold per
  variant; accuracy = fraction of test rectangles classified correctly (logit > 0 = graspable).
- `markdown_tables(...)`: the results in the layout of the paper's Tables I and II.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from deepgrasp_ros.errors import InputError

PAPER_TABLE_I = {'chance': 50.0, 'separate_modalities': 92.8, 'l1_only': 93.7, 'full': 93.7}
PAPER_TABLE_II = {'chance': 50.0, 'rgb_only': 90.3, 'depth_only': 92.4, 'normals_only': 90.3,
                  'depth_normals': 92.8, 'full': 93.7}
TABLE_I_ROWS = (('chance', 'Chance'), ('separate_modalities', 'Sparse AE, separate layer-1 feat.'),
                ('l1_only', 'Sparse AE (L1 reg.)'), ('full', 'Sparse AE, group reg.'))
TABLE_II_ROWS = (('chance', 'Chance'), ('rgb_only', 'RGB'), ('depth_only', 'Depth'), ('normals_only', 'Surf. Normals'),
                 ('depth_normals', 'Depth + Surf. Normals'), ('full', 'RGB + Depth + Surf. Normals'))


@dataclass
class RectangleSet:
    """Features of labelled rectangles with the image each came from."""

    batch: object                      # features.FeatureBatch
    labels: np.ndarray                 # (N,) bool, True = positive (graspable)
    image_numbers: np.ndarray          # (N,) int
    object_ids: dict = field(default_factory=dict)   # image number -> object id (may be empty)
    skipped_rectangles: int = 0
    search: np.ndarray | None = None   # (N,) bool: True = an oracle-judged search sample, not a label (sim only)
    with_search: bool = False          # whether search samples were asked for when the set was loaded

    def __post_init__(self):
        if self.search is None:
            self.search = np.zeros(len(self.labels), bool)

    def __len__(self) -> int:
        return int(len(self.labels))

    def labelled_only(self) -> 'RectangleSet':
        """The Cornell-like labels without the search samples (what recognition accuracy is measured on)."""
        keep = np.flatnonzero(~self.search)
        return RectangleSet(self.batch.take(keep), self.labels[keep], self.image_numbers[keep],
                            dict(self.object_ids), self.skipped_rectangles)

    def joined(self, other: 'RectangleSet') -> 'RectangleSet':
        """These rectangles followed by `other`'s (for example a training fold and its search samples)."""
        from deepgrasp_ros.core.features import FeatureBatch
        return RectangleSet(FeatureBatch.concatenate([self.batch, other.batch]),
                            np.concatenate([self.labels, other.labels]),
                            np.concatenate([self.image_numbers, other.image_numbers]),
                            {**self.object_ids, **other.object_ids}, self.skipped_rectangles + other.skipped_rectangles,
                            np.concatenate([self.search, other.search]), self.with_search or other.with_search)

    @property
    def images(self) -> list[int]:
        return sorted(set(int(n) for n in self.image_numbers))

    def take_images(self, numbers: Sequence[int]) -> 'RectangleSet':
        wanted = set(int(i) for i in numbers)
        keep = np.isin(self.image_numbers, np.asarray(sorted(wanted), dtype=np.int64))
        return RectangleSet(self.batch.take(np.flatnonzero(keep)), self.labels[keep], self.image_numbers[keep],
                            {n: o for n, o in self.object_ids.items() if n in wanted}, 0, self.search[keep],
                            self.with_search)


def load_rectangles(folder, numbers: Sequence[int] | None = None, progress: bool = False,
                    search_samples: bool = False) -> RectangleSet:
    """Features of all positive and negative rectangles of the dataset in `folder` (or of the images `numbers`);
    with search_samples=True also of the oracle-judged search samples (sim/search_samples.py), marked in `search`."""
    from deepgrasp_ros.core.cornell import CornellDataset, iterate_dataset
    from deepgrasp_ros.core.features import FeatureBatch, extract_features, prepare_frame
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f'dataset folder {folder} does not exist')
    dataset = CornellDataset(folder)
    todo = dataset.numbers if numbers is None else sorted(int(n) for n in numbers)
    if not todo:
        raise InputError(f'{folder} holds no images (expected NN/pcdNNNNr.png files in the Cornell layout)')
    batches, labels, owners, objects, skipped, search = [], [], [], {}, 0, []
    with_samples = 0
    iterator = iterate_dataset(dataset, todo)
    if progress:
        from tqdm import tqdm
        iterator = tqdm(iterator, total=len(todo), desc='features', unit='image', dynamic_ncols=True)
    for sample in iterator:
        skipped += sample.skipped_rectangles
        rects = list(sample.positives) + list(sample.negatives)
        truth = [True] * len(sample.positives) + [False] * len(sample.negatives)
        from_search = [False] * len(rects)
        if search_samples and (sample.search_positives or sample.search_negatives):
            with_samples += 1
            extra = list(sample.search_positives) + list(sample.search_negatives)
            rects += extra
            truth += [True] * len(sample.search_positives) + [False] * len(sample.search_negatives)
            from_search += [True] * len(extra)
        if sample.object_id is not None:
            objects[sample.number] = int(sample.object_id)
        if not rects:
            continue
        frame = prepare_frame(sample.color, sample.depth)
        batches.append(extract_features(frame, np.asarray(rects, dtype=np.float64)))
        labels.extend(truth)
        search.extend(from_search)
        owners.extend([sample.number] * len(rects))
    if search_samples and with_samples == 0:
        raise InputError(f'{folder} has no search samples (pcdNNNNspos.txt / sneg.txt); add them with '
                         f'`deepgrasp sim-dataset --out {folder} --search-samples-only --search-samples 8`')
    if not labels:
        raise InputError(f'{folder}: none of its {len(todo)} image(s) has a rectangle in pcdNNNNcpos.txt / '
                         f'cneg.txt ({skipped} skipped for NaN); nothing to train or evaluate on')
    return RectangleSet(FeatureBatch.concatenate(batches), np.asarray(labels, bool), np.asarray(owners, np.int64),
                        objects, skipped, np.asarray(search, bool), search_samples)


def save_rectangles(rects: RectangleSet, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    numbers = np.array(sorted(rects.object_ids), dtype=np.int64)
    np.savez_compressed(path, values=rects.batch.values.astype(np.float16), mask=np.packbits(rects.batch.mask),
                        mask_shape=np.array(rects.batch.mask.shape), labels=rects.labels,
                        image_numbers=rects.image_numbers, object_numbers=numbers,
                        object_values=np.array([rects.object_ids[n] for n in numbers], dtype=np.int64),
                        skipped=np.array(rects.skipped_rectangles), search=rects.search,
                        with_search=np.array(rects.with_search))
    return path


def load_rectangle_cache(path) -> RectangleSet:
    from deepgrasp_ros.core.features import FeatureBatch
    with np.load(path) as data:
        shape = tuple(int(s) for s in data['mask_shape'])
        mask = np.unpackbits(data['mask'], count=int(np.prod(shape))).reshape(shape).astype(bool)
        batch = FeatureBatch(data['values'].astype(np.float32), mask)
        objects = dict(zip(data['object_numbers'].tolist(), data['object_values'].tolist()))
        labels = data['labels'].astype(bool)
        search = data['search'].astype(bool) if 'search' in data.files else np.zeros(len(labels), bool)
        with_search = bool(data['with_search']) if 'with_search' in data.files else False
        return RectangleSet(batch, labels, data['image_numbers'].astype(np.int64), objects,
                            int(data['skipped']), search, with_search)


def first_images(folder, max_images: int | None) -> list[int] | None:
    """The first `max_images` image numbers of a dataset (None = all): a reproducible prefix of a larger dataset."""
    if max_images is None:
        return None
    if max_images < 1:
        raise InputError(f'--max-images must be at least 1, got {max_images}')
    from deepgrasp_ros.core.cornell import list_image_numbers
    return list_image_numbers(folder)[:max_images]


def rectangles_cached(folder, cache=None, progress: bool = False, max_images: int | None = None,
                      search_samples: bool = False) -> RectangleSet:
    """load_rectangles (of the first max_images images, or all), reading / writing the feature cache file `cache`
    when given (stale caches are the caller's business: the cache is keyed by path only, but a cache made with
    and one made without search samples are told apart)."""
    if cache is not None and Path(cache).is_file():
        rects = load_rectangle_cache(cache)
        if rects.with_search != search_samples:
            raise InputError(f'feature cache {cache} was made {"with" if rects.with_search else "without"} search '
                             f'samples; use another --cache path (or delete it) for a run '
                             f'{"with" if search_samples else "without"} --search-samples')
        numbers = first_images(folder, max_images)
        return rects if numbers is None else rects.take_images(numbers)
    rects = load_rectangles(folder, first_images(folder, max_images), progress=progress,
                            search_samples=search_samples)
    if cache is not None:
        save_rectangles(rects, cache)
    return rects


def rectangle_kinds(folder, rects: RectangleSet) -> np.ndarray | None:
    """The kind of every labelled rectangle ('positive', or the simulator's negative kind: 'misaligned',
    'long_side', 'too_wide', 'over_edge', 'failed_candidate', 'table'), from the `negative_kinds` the simulator
    writes per image into DIR/dataset.json; 'unknown' where an image's counts do not match (rectangles skipped
    for NaN). None for datasets without kinds (Cornell). Search samples are 'search'."""
    import json

    path = Path(folder) / 'dataset.json'
    try:
        images = json.loads(path.read_text(encoding='utf-8')).get('images')
    except (OSError, ValueError):
        return None
    if not isinstance(images, list) or not any('negative_kinds' in im for im in images if isinstance(im, dict)):
        return None
    negative_kinds = {int(im['number']): list(im.get('negative_kinds') or []) for im in images
                      if isinstance(im, dict) and 'number' in im}
    kinds = np.full(len(rects), 'unknown', dtype=object)
    kinds[rects.search] = 'search'
    labelled = np.flatnonzero(~rects.search)
    numbers = rects.image_numbers[labelled]
    for number in np.unique(numbers):
        rows = labelled[numbers == number]            # positives first, then negatives (load_rectangles)
        truth = rects.labels[rows]
        names = negative_kinds.get(int(number))
        if names is None or len(names) != np.count_nonzero(~truth) or truth[np.count_nonzero(truth):].any():
            continue
        kinds[rows] = ['positive'] * int(np.count_nonzero(truth)) + names
    return kinds


def accuracy_by_kind(logits: np.ndarray, labels: np.ndarray, kinds: np.ndarray) -> dict:
    """{kind: {'rectangles': n, 'accuracy': fraction right}}, most frequent kind first."""
    right = (np.asarray(logits) > 0) == np.asarray(labels, bool)
    names, counts = np.unique(kinds.astype(str), return_counts=True)
    return {str(name): {'rectangles': int(count), 'accuracy': float(right[kinds == name].mean())}
            for name, count in sorted(zip(names, counts), key=lambda item: -item[1])}


def reserved_objects(object_ids: dict) -> list[int]:
    """Object ids 900..999 (random_urdfs reserved for final testing) present in a dataset."""
    return sorted({int(o) for o in object_ids.values() if 900 <= int(o) <= 999})


def folds_for(rects: RectangleSet, split: str, k: int, seed: int) -> list[list[int]]:
    from deepgrasp_ros.core.splits import image_folds, object_folds
    if split == 'image':
        return image_folds(rects.images, k, seed)
    if split == 'object':
        return object_folds(rects.images, rects.object_ids, k, seed)
    raise InputError(f"split must be 'image' or 'object', not {split!r}")


def split_validation(rects: RectangleSet, split: str, target_rectangles: int = 300,
                     seed: int = 0) -> tuple[list[int], list[int]]:
    """(pool images, validation images): whole images (whole objects when split='object') chosen at random until
    about `target_rectangles` rectangles are in the validation set (at most a fifth of the data)."""
    rng = np.random.default_rng(seed + 7919)
    per_image = {n: int(c) for n, c in zip(*np.unique(rects.image_numbers, return_counts=True))}
    if split == 'object':
        if any(rects.object_ids.get(n) is None for n in per_image):
            raise InputError('an object-wise split needs object ids for every image (objects.txt)')
        units: dict = {}
        for n in per_image:
            units.setdefault(rects.object_ids[n], []).append(n)
        groups = [units[key] for key in sorted(units)]
    else:
        groups = [[n] for n in sorted(per_image)]
    order = rng.permutation(len(groups))
    limit = min(target_rectangles, len(rects) // 5)
    validation, count = [], 0
    for index in order:
        if count >= limit:
            break
        validation.extend(groups[index])
        count += sum(per_image[n] for n in groups[index])
    pool = sorted(set(per_image) - set(validation))
    return pool, sorted(validation)


def _labels(rects: RectangleSet) -> np.ndarray:
    return rects.labels.astype(np.float64)


def cross_validate(rects: RectangleSet, variants: Sequence[str], config, split: str = 'object', k: int = 5,
                   seed: int = 0, folds_to_run: int | None = None, validation_rectangles: int = 300,
                   progress: bool = False, log=print, on_fold=None, train_samples: RectangleSet | None = None
                   ) -> dict:
    """k-fold recognition CV for each variant: one network (config.hidden) per fold, trained on the other folds.

    config: a training.TrainConfig (its variant field is replaced per variant). With a validation set the epoch is
    chosen per fold on it (config.select_epoch_on_validation). folds_to_run < k runs only the first folds (report
    says how many ran). on_fold(results) is called after every fold with the results so far (for saving partial
    results of long runs). train_samples: extra training rows (label-matched search samples) whose training-fold
    images join each fold's training set; validation and test stay `rects`.
    """
    from deepgrasp_ros.core.training import accuracy, augmented, make_preprocessor, train_network
    pool, validation = split_validation(rects, split, validation_rectangles, seed) if validation_rectangles else \
        (rects.images, [])
    pool_rects = rects.take_images(pool)
    val_rects = rects.take_images(validation) if validation else None
    folds = folds_for(pool_rects, split, k, seed)
    n_run = k if folds_to_run is None else max(1, min(k, int(folds_to_run)))
    results: dict = {'split': split, 'k': k, 'folds_run': n_run, 'seed': seed,
                     'validation_images': validation,
                     'validation_rectangles': 0 if val_rects is None else len(val_rects),
                     'pool_images': len(pool), 'pool_rectangles': len(pool_rects),
                     'positive_fraction': float(rects.labels.mean()), 'variants': {}}
    from deepgrasp_ros.core.splits import fold_train_test
    for variant in variants:
        cfg = replace(config, variant=variant)
        fold_results = []
        for fold in range(n_run):
            train_numbers, test_numbers = fold_train_test(folds, fold)
            train, test = pool_rects.take_images(train_numbers), pool_rects.take_images(test_numbers)
            if train_samples is not None:
                train = train.joined(train_samples.take_images(train_numbers))
            train_batch, train_labels = augmented(train.batch, _labels(train), cfg.augment)
            pre = make_preprocessor(variant).fit(train_batch)
            x, s = pre.transform_parts(train_batch)
            val = None
            if val_rects is not None and len(val_rects):
                val = (pre.transform(val_rects.batch)[0], _labels(val_rects))
            t0 = time.perf_counter()
            net, report = train_network(x, s, train_labels, pre.modes, cfg, val, progress, f'{variant} fold {fold}')
            seconds = time.perf_counter() - t0
            test_acc = accuracy(net.logits(pre.transform(test.batch)[0]), test.labels)
            from deepgrasp_ros.core.feature_figure import mean_modes_used, modes_used_summary
            entry = {'fold': fold, 'train_rectangles': len(train), 'test_rectangles': len(test),
                     'test_images': len(test_numbers), 'accuracy': test_acc,
                     'train_accuracy': report['train_accuracy'],
                     'validation_accuracy': report.get('validation_accuracy'),
                     'mean_modes_used_pretrained': mean_modes_used(report['pretrained_layer1']),
                     'mean_modes_used_final': mean_modes_used(net.w1.T),
                     'modes_used_pretrained': modes_used_summary(report['pretrained_layer1']),
                     'modes_used_final': modes_used_summary(net.w1.T),
                     'train_seconds': seconds,
                     'chosen_epoch': _chosen_epoch(report, cfg)}
            fold_results.append(entry)
            log(f'{variant} fold {fold + 1}/{n_run}: accuracy {100 * test_acc:.1f}% '
                f'({len(test)} test rectangles, {seconds:.0f} s)')
            results['variants'][variant] = _summarise(fold_results, cfg)
            if on_fold is not None:
                on_fold(results)
    return results


def _summarise(fold_results: list[dict], cfg) -> dict:
    accs = np.array([f['accuracy'] for f in fold_results])
    return {
        'recognition_accuracy': float(accs.mean()),
        'std': float(accs.std(ddof=1)) if len(accs) > 1 else 0.0,
        'folds': fold_results,
        'mean_modes_used_pretrained': float(np.mean([f['mean_modes_used_pretrained'] for f in fold_results])),
        'mean_modes_used_final': float(np.mean([f['mean_modes_used_final'] for f in fold_results])),
        'modes_used_pretrained': {t: float(np.mean([f['modes_used_pretrained'][t] for f in fold_results]))
                                  for t in fold_results[0]['modes_used_pretrained']},
        'modes_used_final': {t: float(np.mean([f['modes_used_final'][t] for f in fold_results]))
                             for t in fold_results[0]['modes_used_final']},
        'config': cfg.as_dict(),
    }


def _chosen_epoch(report: dict, cfg) -> int | None:
    history = report.get('history') or []
    if not cfg.select_epoch_on_validation or not history or history[0].get('validation_accuracy') is None:
        return None
    eligible = [h for h in history if h['epoch'] > cfg.classifier_epochs]
    return max(eligible, key=lambda h: h['validation_accuracy'])['epoch'] if eligible else None


def _pct(value) -> str:
    return '—' if value is None or (isinstance(value, float) and np.isnan(value)) else f'{100 * value:.1f}'


def markdown_tables(cv: dict | None) -> str:
    """Tables I and II (recognition accuracy, %) with the paper's numbers beside ours (Table III, detection, is
    core/detection_metrics.detection_table)."""
    lines: list[str] = []
    if cv:
        variants = cv['variants']
        note = f"{cv['split']}-wise {cv['k']}-fold CV"
        if cv['folds_run'] < cv['k']:
            note += f" (only {cv['folds_run']} of {cv['k']} folds run)"

        def row(key, label, paper):
            if key == 'chance':
                return f'| {label} | 50.0 | {paper[key]:.1f} |'
            v = variants.get(key)
            ours = '— (not run)' if v is None else f"{_pct(v['recognition_accuracy'])} ± {_pct(v['std'])}"
            extra = ''
            if v is not None and v['folds'] and len(v['folds']) < cv['k']:
                extra = f" ({len(v['folds'])} fold{'s' if len(v['folds']) > 1 else ''})"
            return f'| {label} | {ours}{extra} | {paper[key]:.1f} |'

        lines += [f'Table I: recognition accuracy (%), {note}', '', '| Algorithm | Ours | Paper (Cornell) |',
                  '|---|---|---|']
        lines += [row(key, label, PAPER_TABLE_I) for key, label in TABLE_I_ROWS]
        lines += ['', f'Table II: recognition accuracy (%) by input modality, {note}', '',
                  '| Modes | Ours | Paper (Cornell) |', '|---|---|---|']
        lines += [row(key, label, PAPER_TABLE_II) for key, label in TABLE_II_ROWS]
        mode_rows = [(k, v) for k, v in variants.items() if k in ('full', 'l1_only', 'separate_modalities')]
        if mode_rows:
            thresholds = list(mode_rows[0][1]['modes_used_pretrained'])
            lines += ['', 'Mean number of input modes (of 7) used per first-layer unit: a mode counts as used when '
                      "its max |w| is at least t times the unit's largest per-mode max |w|", '',
                      '| Variant | ' + ' | '.join(f'pretrained, t={t}' for t in thresholds) + ' | '
                      + ' | '.join(f'fine-tuned, t={t}' for t in thresholds) + ' |',
                      '|---|' + '---|' * (2 * len(thresholds))]
            lines += [f'| {k} | ' + ' | '.join(f"{v['modes_used_pretrained'][t]:.2f}" for t in thresholds) + ' | '
                      + ' | '.join(f"{v['modes_used_final'][t]:.2f}" for t in thresholds) + ' |'
                      for k, v in mode_rows]
    return '\n'.join(lines) + '\n'
