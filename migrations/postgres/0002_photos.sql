-- The photos of annotated images (uploaded by the web annotator), one per
-- (annotation set, image id); the file lives in the template's directory.

CREATE TABLE photos (
    annotation_set_id BIGINT NOT NULL REFERENCES annotation_sets (id),
    image_id TEXT COLLATE "C" NOT NULL,
    content_type TEXT NOT NULL,
    file TEXT NOT NULL,
    bytes BIGINT NOT NULL,
    sha256 TEXT NOT NULL,
    created_at BIGINT NOT NULL,
    PRIMARY KEY (annotation_set_id, image_id)
);
