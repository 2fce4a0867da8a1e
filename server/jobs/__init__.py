"""Background jobs: a jobs table (server.models.Job), kinds that name importable functions, worker
processes that run them with a Progress stored in the table, and a dispatcher thread in the server."""
