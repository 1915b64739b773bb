"""Pure models: nothing here imports SUMO or the solver wrapper."""
