# Where inputs are found: unpred.schema.PathsConfig (data_dir: data).
