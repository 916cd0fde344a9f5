-- fauna serve: templates, annotation sets, jobs with their progress and
-- events, result files and species priors. Times are Unix milliseconds.

CREATE TABLE templates (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    name TEXT NOT NULL,
    species TEXT,
    format TEXT NOT NULL,
    target_tets INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    surface_vertices INTEGER NOT NULL,
    surface_faces INTEGER NOT NULL,
    tet_vertices INTEGER NOT NULL,
    tets INTEGER NOT NULL,
    report TEXT NOT NULL,
    -- the uploaded mesh and the prepared files, under the data directory
    dir TEXT NOT NULL,
    mesh_file TEXT NOT NULL,
    mesh_sha256 TEXT NOT NULL,
    created_at INTEGER NOT NULL
);

CREATE TABLE annotation_sets (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    template_id INTEGER NOT NULL REFERENCES templates (id),
    name TEXT,
    images INTEGER NOT NULL,
    clicks INTEGER NOT NULL,
    annotations TEXT NOT NULL,
    created_at INTEGER NOT NULL
);
CREATE INDEX annotation_sets_template ON annotation_sets (template_id);

CREATE TABLE priors (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    species TEXT NOT NULL,
    name TEXT NOT NULL,
    job_id INTEGER NOT NULL REFERENCES jobs (id),
    template_id INTEGER NOT NULL REFERENCES templates (id),
    tets INTEGER NOT NULL,
    file TEXT NOT NULL,
    sha256 TEXT NOT NULL,
    created_at INTEGER NOT NULL,
    UNIQUE (species, name)
);

CREATE TABLE jobs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    template_id INTEGER NOT NULL REFERENCES templates (id),
    annotation_set_id INTEGER NOT NULL REFERENCES annotation_sets (id),
    -- JSON list of image ids of the set, or NULL for all of them
    image_ids TEXT,
    mode TEXT NOT NULL,
    solver TEXT NOT NULL,
    params TEXT NOT NULL,
    prior_id INTEGER REFERENCES priors (id),
    status TEXT NOT NULL CHECK (status IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    attempt INTEGER NOT NULL DEFAULT 0,
    max_attempts INTEGER NOT NULL,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    lease_owner TEXT,
    lease_expires_at INTEGER,
    error TEXT,
    -- the last progress record of the current attempt
    summary TEXT,
    result_dir TEXT,
    created_at INTEGER NOT NULL,
    started_at INTEGER,
    finished_at INTEGER,
    updated_at INTEGER NOT NULL
);
CREATE INDEX jobs_queue ON jobs (status, created_at, id);
CREATE INDEX jobs_template ON jobs (template_id);

CREATE TABLE progress (
    job_id INTEGER NOT NULL REFERENCES jobs (id),
    attempt INTEGER NOT NULL,
    step INTEGER NOT NULL,
    record TEXT NOT NULL,
    PRIMARY KEY (job_id, attempt, step)
);

CREATE TABLE events (
    job_id INTEGER NOT NULL REFERENCES jobs (id),
    seq INTEGER NOT NULL,
    event TEXT NOT NULL,
    data TEXT NOT NULL,
    created_at INTEGER NOT NULL,
    PRIMARY KEY (job_id, seq)
);

CREATE TABLE results (
    job_id INTEGER NOT NULL REFERENCES jobs (id),
    name TEXT NOT NULL,
    bytes INTEGER NOT NULL,
    sha256 TEXT NOT NULL,
    PRIMARY KEY (job_id, name)
);
