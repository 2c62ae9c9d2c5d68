"""The problem model: plant families, design points and rules, envelopes, the Problem, scenario loading."""
