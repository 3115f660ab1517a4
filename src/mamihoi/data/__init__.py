"""Data: the FullBodyManipulation reader, windows, BPS and SDF geometry, caches, text embeddings and the DataModule.

``from mamihoi.data import HOIDataModule, WindowOptions, read_fullbody, ObjectLibrary``. Names are imported on
first use, so ``import mamihoi.data.bps`` does not pull in Lightning. The batch types live in :mod:`mamihoi.format`.
"""

from mamihoi._exports import lazy_exports

_EXPORTS = {
    "HOIDataModule": "mamihoi.data.datamodule",
    "read_fullbody": "mamihoi.data.fullbody", "FullBodyData": "mamihoi.data.fullbody",
    "ReaderConfig": "mamihoi.data.fullbody", "SequenceRecord": "mamihoi.data.fullbody",
    "DatasetFormatError": "mamihoi.data.fullbody",
    "WindowConfig": "mamihoi.data.windows",
    **{name: "mamihoi.data.options" for name in ("ReaderOptions", "WindowOptions", "TextOptions", "BPSOptions",
                                                 "SDFOptions")},
    "HOIWindowDataset": "mamihoi.data.dataset", "collate_hoi": "mamihoi.data.dataset",
    "ObjectLibrary": "mamihoi.data.objects", "load_object_mesh": "mamihoi.data.objects",
    "SDFGrid": "mamihoi.data.sdf_grid", "compute_sdf_grid": "mamihoi.data.sdf_grid",
    "load_sdf_grid": "mamihoi.data.sdf_grid",
    "RestFrameBPS": "mamihoi.data.bps", "bps_offsets": "mamihoi.data.bps",
    "CLIPTextEncoder": "mamihoi.data.text_encoder", "TextEncoderWeightsError": "mamihoi.data.text_encoder",
    # the batch types moved to the vocabulary layer; still reachable here
    "HOIBatch": "mamihoi.format.batch", "HOIMotion": "mamihoi.format.batch",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
