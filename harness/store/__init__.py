"""The store stage: the append-only Parquet results store, its schema and its migrations.

The runner writes it, analysis and publishing read it; it imports only the base.
"""
