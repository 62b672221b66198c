"""ui: the interactive tools in the browser (a local viser web app), thin pages over the tool packages."""
