"""Cross-file checks, each in one place.

oprl's files refer to each other (a pool to its dataset, queries to their pool, labels to their
dataset, a reward model to the observations it takes, a policy to its dataset), and every
stage that combines two of them checks that they belong together with these functions, so the
same mismatch gives the same one-line error wherever it is found:

* :func:`check_same_dataset` -- two files refer to the same dataset (by SHA-256);
* :func:`check_labels_for_pool` -- labels were given on the pool's dataset;
* :func:`check_pool_dataset` -- a pool's snippets fit a dataset's rows and episodes;
* :func:`check_model_fits` -- a reward model takes the dataset's observations (and actions).

Output names are derived in one place too (:func:`oprl_cli.paths.derive_output`), and JSON
values are made in one (:func:`oprl_cli.formats.common.jsonable`).
"""

from __future__ import annotations

from oprl_cli.errors import FormatError, OprlError
from oprl_cli.reward.pool import check_labels_for_pool, check_pool_dataset

__all__ = ["check_same_dataset", "check_labels_for_pool", "check_pool_dataset",
           "check_model_fits"]


def check_same_dataset(sha_a: str | None, sha_b: str | None, where, what: str,
                       fix: str) -> None:
    """Two files refer to one dataset: their SHA-256 are equal (an empty one is unknown and
    passes). ``where``: the file named in the error (None: ``what`` names it); ``what``: what
    is wrong; ``fix``: how to fix it."""
    if sha_a and sha_b and sha_a != sha_b:
        if where is None:
            raise OprlError(f"{what}; {fix}")
        raise FormatError(where, what, fix)


def check_model_fits(model, ds, where=None, dataset_desc: str = "dataset",
                     fix: str = "use a reward model fitted on this dataset") -> None:
    """A reward model takes ``ds``'s observations (and its actions, if it uses them)."""
    if int(model.obs_dim) != ds.obs_dim:
        raise FormatError(where, f"model expects obs_dim {model.obs_dim}, {dataset_desc} has "
                          f"{ds.obs_dim} (observations of size {model.obs_dim}, not "
                          f"{ds.obs_dim})", fix)
    act_dim = getattr(model, "act_dim", None)
    if getattr(model.config, "use_actions", False) and act_dim is not None and \
            act_dim != ds.act_dim:
        raise FormatError(where, f"model expects act_dim {act_dim}, {dataset_desc} has "
                          f"{ds.act_dim}", fix)
