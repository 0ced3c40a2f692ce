"""The plugin contract: stage base classes, the table of stage kinds, the hook spec, the plugin registry, and the
configuration that resolves every stage against its plugin's own model. Imports only ``slamkit.core``."""
