"""peginsert.pipelines."""
