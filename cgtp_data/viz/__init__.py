"""Pictures of samples and stores for people (matplotlib, Agg backend; never imported by the model)."""
