"""The HDF5 files MyRMB writes. This package is the only code that knows their layout.

Two kinds of file:

- a *references* file (``myrmb references``): clean samples only, one group per task;
- a *dataset* file (``myrmb build-dataset``): per task group, N rows each (every reference followed by
  its distorted versions), one HDF5 dataset per field of ``fields(task)``.

Four modules, each using only those above it:

- ``schema``: what a file holds (``FIELDS``, the one table the writer, ``validate``, the PyTorch
  Dataset and DATASET_CARD.md read), derived from the task and distortion registries;
- ``integrity``: opening a file safely, its typed attributes, its digests and ``validate``;
- ``reader``: ``DatasetFile``, the one door every other module reads a build through;
- ``writer``: references files and ``DatasetWriter``;
- ``published``: the published builds' labels, which ``validate --expect`` checks a rebuild against.

Above them: ``references`` (``myrmb references``: a source's clean samples written to a references file),
``dataset`` (``MyRMBDataset``, the PyTorch Dataset) and ``compare`` (``myrmb compare``).
"""

from myrmb_data.store.integrity import (  # noqa: F401
    ATTRIBUTES,
    ATTRS_DIGEST_SINCE,
    MAX_ATTR_BYTES,
    PUBLISHED_DIGESTS,
    attr,
    attrs_digest,
    check_layout,
    check_rows,
    check_storage,
    content_digest,
    content_mib,
    decode,
    distortion_names,
    file_params,
    hdf5_versions,
    iter_datasets,
    open_file,
    read_attrs,
    trusted_digest,
    verify_content,
)
from myrmb_data.store.published import validate  # noqa: F401  (integrity's, and published builds')
from myrmb_data.store.reader import (  # noqa: F401
    DatasetFile,
    dataset_digest,
    read_references,
)
from myrmb_data.store.schema import (  # noqa: F401
    COMPRESSIONS,
    DEFAULT_COMPRESSION,
    DEFAULT_PARAMS,
    DISTORTION_NONE,
    FIELDS,
    INDEX_COLUMNS,
    JUDGE_PREFIX,
    KIND_DATASET,
    KIND_REFERENCES,
    KIND_SHARD,
    MAX_JUDGES,
    MIB,
    ROW_COLUMNS,
    SCHEMA_VERSION,
    SPLITS,
    STRING,
    Field,
    dataset_bytes,
    decision_rows,
    fields,
    judge_fields,
    panel_ed,
    param_fields,
    params_of,
    q_from_ed,
    sample_id,
    stored_path,
)
from myrmb_data.store.writer import (  # noqa: F401
    DatasetWriter,
    normalise_q,
    write_references,
)
