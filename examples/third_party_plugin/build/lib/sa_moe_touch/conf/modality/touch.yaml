_plugin_: touch
