/* DICOM for brdfctl (docs/brdfctl.md, "Clinical use: from a segmentation
 * to the PACS"): the rendered preview as a Secondary Capture image, and a
 * C-STORE of such a file to a PACS. Both are DCMTK's work; client/dicom.cpp,
 * the only C++ in brdfctl, is behind this C interface.
 *
 * Functions return 0 or a negative errno with *err naming what is wrong;
 * ret_ outputs are untouched on failure. */
#ifndef BRDFCTL_DICOM_H
#define BRDFCTL_DICOM_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#include "error.h"

#define DICOM_UID_MAX 65      /* 64 characters and the NUL */
#define DICOM_LO_MAX 64       /* LO: PatientID, SeriesDescription */
#define DICOM_PN_MAX 64       /* PN: one component group */
#define DICOM_AE_MAX 16       /* AE titles */
#define DICOM_MAX_FRAMES 1024 /* a multi-frame image, e.g. an orbit */

/* What a Secondary Capture holds. Patient and study come from `like` (any
 * DICOM file of the study: its patient and study attributes are copied)
 * or, without one, from patient_id (required) and patient_name (may be
 * NULL: present, empty), in a new study. Series and instance are always
 * new. */
struct dicom_sc {
        uint32_t width, height;
        uint32_t n_frames;        /* 1: Secondary Capture; more: Multi-frame True Color SC */
        const uint8_t *rgb;       /* n_frames frames of width x height RGB, 8 bits, rows top first */
        const char *like;         /* reference DICOM file, or NULL */
        const char *patient_id, *patient_name;
        const char *series_description; /* cut to 64 characters */
        const char *comments;     /* ImageComments: the settings in full */
        const char *software;     /* SoftwareVersions, e.g. "brdfctl 0.1.0" */
        bool burned_in_annotation; /* text drawn into the pixels */
};

/* Identifiers of the instance written or sent. */
struct dicom_ids {
        char patient_id[DICOM_LO_MAX + 1];
        char study_uid[DICOM_UID_MAX], series_uid[DICOM_UID_MAX], sop_uid[DICOM_UID_MAX];
        char sop_class_uid[DICOM_UID_MAX];
};

/* Checks a --patient-id / --patient-name value (length, no backslash or
 * control characters); what names the option in the message. */
int dicom_check_lo(const char *what, const char *value, size_t max, struct core_error *err);

/* Reads a reference file and checks it has what is copied (a PatientID and
 * a StudyInstanceUID): before the render, so a wrong file costs nothing. */
int dicom_check_like(const char *path, struct core_error *err);

/* Encodes the image (Explicit VR Little Endian, with the file meta header)
 * into a malloc'd buffer. */
int dicom_sc_encode(const struct dicom_sc *sc, void **ret_buf, size_t *ret_len, struct dicom_ids *ret_ids,
                    struct core_error *err);

/* C-STORE. */
struct dicom_peer {
        const char *host;
        uint16_t port;
        const char *aet;        /* ours, the calling AE title */
        const char *called_aet; /* the PACS's */
        unsigned timeout_s;     /* TCP connect, association, each reply */
};

/* Why a send failed (brdfctl's exit codes 7..10, docs/brdfctl.md). */
enum dicom_send_failure {
        DICOM_SEND_FAILED_NONE = 0,
        DICOM_SEND_FAILED_NETWORK,  /* no connection, no answer in time, connection lost */
        DICOM_SEND_FAILED_REJECTED, /* association rejected (for a reason other than AE titles) */
        DICOM_SEND_FAILED_AE_TITLE, /* rejected: called or calling AE title not recognised */
        DICOM_SEND_FAILED_STORE,    /* associated, but the image was not stored */
        DICOM_SEND_FAILED_FILE,     /* not a DICOM file that can be sent */
};

struct dicom_send_result {
        struct dicom_ids ids;
        uint16_t status; /* the C-STORE response status: 0, or a warning (0xB000, 0xB007, 0xB006) */
};

/* Sends the DICOM file at path in one association. On failure *ret_why
 * says which kind (it is set even then). */
int dicom_send(const char *path, const struct dicom_peer *peer, struct dicom_send_result *ret,
               enum dicom_send_failure *ret_why, struct core_error *err);

/* brdfctl loads DCMTK only when a command writes, checks or sends DICOM:
 * dicom.cpp is also built as the module brdfctl-dicom.so, which exports
 * this table (client/modules.c). */
struct dicom_module {
        int (*check_lo)(const char *what, const char *value, size_t max, struct core_error *err);
        int (*check_like)(const char *path, struct core_error *err);
        int (*sc_encode)(const struct dicom_sc *sc, void **ret_buf, size_t *ret_len, struct dicom_ids *ret_ids,
                         struct core_error *err);
        int (*send)(const char *path, const struct dicom_peer *peer, struct dicom_send_result *ret,
                    enum dicom_send_failure *ret_why, struct core_error *err);
};
#define DICOM_MODULE_SYMBOL "brdfctl_dicom_module"

#ifdef __cplusplus
}
#endif

#endif
