"""Motor presets shipped with labrig (package data: ``*.toml``, read by ``load_motor``)."""
