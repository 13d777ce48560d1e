"""Power-label datasets: collection (``tmskills collect``) and loading."""

from tmskills.data.collect import collect
from tmskills.data.config import CollectConfig, load_config
from tmskills.data.dataset import load_dataset, manifest_of
from tmskills.schema import COLUMNS, SCHEMA_VERSION

__all__ = ["COLUMNS", "SCHEMA_VERSION", "CollectConfig", "collect", "load_config", "load_dataset", "manifest_of"]
