"""Export the student's planner features (F_I, F_S) for every sample of a dataset.

The planner trains on the same tokens the reliability service publishes at run time, so they are
computed by the same predictor, from the stereo depth a real system would have, and written as
<out>/<split>.npz with 'image_tokens' (N, N_I, C_I) and 'reliability_tokens' (N, N_S, C_S),
float16, row i = sample i of the split in the reader's order.
"""

import json
import logging
from pathlib import Path

import numpy as np

from trustnav_reliability.runtime import ReliabilityPredictor
from trustnav_schemas.dataset import open_dataset

logger = logging.getLogger(__name__)


def export_features(
    data_dir: Path,
    out_dir: Path,
    checkpoint: Path | None = None,
    splits: tuple[str, ...] = ("train", "val", "test"),
    progress=None,
    threads: int | None = None,
) -> dict:
    """Write one features file per split; returns {split: n_samples, 'model_id', 'grid'}."""
    datasets = {split: open_dataset(data_dir, split, verify="fast") for split in splits}
    predictor = ReliabilityPredictor.load(checkpoint, threads=threads)
    out_dir.mkdir(parents=True, exist_ok=True)  # after the inputs are known to be good
    summary: dict = {"model_id": predictor.model_id, "grid": list(predictor.token_grid)}
    for split, dataset in datasets.items():
        if len(dataset) == 0:
            continue
        image, reliability = [], []
        for i, sample in enumerate(dataset):
            prediction = predictor.predict(sample.rgb, sample.depth_stereo)
            image.append(prediction.image_tokens.astype(np.float16))
            reliability.append(prediction.reliability_tokens.astype(np.float16))
            if progress is not None:
                progress(split, i + 1, len(dataset))
        path = out_dir / f"{split}.npz"
        np.savez(path, image_tokens=np.stack(image), reliability_tokens=np.stack(reliability))
        summary[split] = len(dataset)
        logger.info("wrote %s: %d samples, grid %s", path, len(dataset), predictor.token_grid)
    (out_dir / "features.json").write_text(
        json.dumps({**summary, "checkpoint": str(checkpoint)}, indent=2)
    )
    return summary
