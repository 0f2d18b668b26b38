"""Control laws, mixer and helpers as plain scalar functions: one source for one vehicle and for many."""
