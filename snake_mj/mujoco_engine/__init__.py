"""The MuJoCo engine: the MJCF of models/ through MjSpec (model, chain_model) and its runner (sim)."""
