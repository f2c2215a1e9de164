"""The LoCUS ground station: links, fleet, mission runner and the ``locus`` command line."""
