"""vico.localizers: the Localizer protocol, the registry, one module per localizer family."""
