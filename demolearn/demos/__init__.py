"""Where demonstrations come from: scripted demonstrators, operator profiles, dataset recipes."""
