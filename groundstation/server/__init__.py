"""The station as its own process: ``groundstation serve`` runs the engine headless behind a local control
endpoint; the TUI attaches to it as a client (``protocol`` on the wire, ``endpoint`` where it lives, ``server``
the station's side, ``client`` the TUI's side, ``spawn`` starting a station for ``groundstation tui``)."""
