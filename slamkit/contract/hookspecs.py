"""The plugin contract: the hooks slamkit calls.

A plugin module, registered under the ``slamkit.plugins`` entry-point group, implements them with
``@slamkit.hookimpl``. The one hook today adds plugin classes to the registry it receives; a class's kind is the
stage base class it derives from (``slamkit.contract.kinds``):

```python
@hookimpl
def slamkit_register_plugins(registry: PluginRegistry) -> None:
    registry.add(MyDetector)
```
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:
    from .registry import PluginRegistry

PROJECT = "slamkit"
hookspec = pluggy.HookspecMarker(PROJECT)


@hookspec
def slamkit_register_plugins(registry: PluginRegistry) -> None:
    """Add plugin classes with ``registry.add(cls)``: sources, preprocessors, feature extractors, matchers,
    estimators, registrations, keyframe policies, backends, place recognizers and sinks alike."""
