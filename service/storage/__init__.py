"""Storage: the SQL schema, engines and migrations, map rows and snapshot formats."""
