/* Volumes to surfaces: segmentation label maps and scalar scans (NIfTI-1/2,
 * NRRD, DICOM series) turned into triangle meshes in patient space with
 * VTK (client/volume.cc, the only C++ of brdfctl; built with
 * -Dvolumes=enabled|auto when libvtk9-dev is installed).
 *
 * Pipeline per surface: the file's reader (vtkNIFTIImageReader,
 * vtkNrrdReader, vtkDICOMImageReader), vtkDiscreteFlyingEdges3D (one label)
 * or vtkFlyingEdges3D (iso threshold), the voxel-to-patient transform,
 * vtkWindowedSincPolyDataFilter, vtkQuadricDecimation, vtkPolyDataNormals.
 * Coordinates are millimetres in LPS (DICOM's patient axes: +x towards the
 * patient's left, +y posterior, +z superior) or, on request, RAS (NIfTI's
 * and 3D Slicer's: +x right, +y anterior, +z superior). */
#ifndef BRDFCTL_VOLUME_H
#define BRDFCTL_VOLUME_H

#include <stdbool.h>
#include <stdint.h>

#include "brdfclient.h"
#include "error.h"

#ifdef __cplusplus
extern "C" {
#endif

/* What one volume may bring: 256 Mi voxels (a 512 x 512 x 1024 CT), 256
 * labels (each becomes a mesh and a material), 32 Mi triangles extracted
 * per surface before decimation (mesh import's limit, MESH_MAX_TRIANGLES).
 * The file itself is checked before its voxels are read. */
#define VOLUME_MAX_VOXELS (256ull << 20)
#define VOLUME_MAX_LABELS 256u
#define VOLUME_MAX_TRIANGLES (32u << 20)
#define VOLUME_MAX_SMOOTH_ITERATIONS 1000u

struct volume_request {
        const char *path;           /* .nii, .nii.gz, .nrrd, .nhdr or a DICOM series folder */
        bool threshold_mode;        /* scalar scan: one iso surface at threshold */
        double threshold;
        const int64_t *labels;      /* label map: these labels; n_labels 0 = every non-zero one */
        uint32_t n_labels;
        uint32_t smooth_iterations; /* windowed-sinc iterations, 0: none */
        uint32_t target_triangles;  /* per surface, quadric decimation down to this; 0: keep */
        bool ras;                   /* RAS instead of LPS */
        uint64_t max_voxels;        /* 0: VOLUME_MAX_VOXELS */
        uint32_t max_triangles;     /* per extracted surface; 0: VOLUME_MAX_TRIANGLES */
};

struct volume_surface {
        int64_t label;          /* the label, or 0 for a threshold surface */
        struct brdfc_mesh mesh; /* material 0; unit normals */
        uint32_t extracted_triangles; /* before decimation */
};

struct volume_result {
        struct volume_surface *surfaces;
        uint32_t n_surfaces;
        int dims[3];
        double spacing[3];      /* mm, lengths of the voxel axes */
        char format[16];        /* "NIfTI", "NRRD", "DICOM" */
        double seconds;         /* wall time of reading and extraction */
};

/* True when brdfctl was built with VTK (-Dvolumes). */
bool volume_supported(void);

/* Reads the volume and extracts its surfaces, in a worker thread: the
 * calling thread polls the cancel function (mesh_import_set_cancel) and,
 * when volume_set_progress(true) was called, draws progress on stderr.
 * Errors name the file and what is wrong: "seg.nii.gz: 2000 x 2000 x 900
 * = 3600000000 voxels, more than the limit of 268435456". *ret untouched
 * on failure. */
int volume_extract(const struct volume_request *q, struct volume_result *ret, struct core_error *err);

void volume_result_free(struct volume_result *r);

/* Progress on stderr while extracting (brdfctl: when stderr is a
 * terminal and --no-progress is not given). Set before any extraction. */
void volume_set_progress(bool on);

/* brdfctl loads VTK only for a scene with volumes: volume.cc is also
 * built as the module brdfctl-volume.so, which exports this table
 * (client/modules.c; the process start without VTK's libraries is about
 * 28 ms of CPU shorter, docs/brdfctl.md "Mesh cache"). */
struct volume_module {
        bool (*supported)(void);
        int (*extract)(const struct volume_request *q, struct volume_result *ret, struct core_error *err);
        void (*result_free)(struct volume_result *r);
        void (*set_progress)(bool on);
};
#define VOLUME_MODULE_SYMBOL "brdfctl_volume_module"

#ifdef __cplusplus
}
#endif

#endif
