"""Built-in demo scenes and the Fig. 5 demo (``python -m rain_addon.demo``)."""
