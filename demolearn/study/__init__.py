"""The paper's studies as data: specs, a resumable runner, a results store, tables."""
