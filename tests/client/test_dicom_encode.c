/* The DICOM encoder (client/dicom.h) on its own, for what brdfctl's command
 * line does not reach yet: a Multi-frame True Color Secondary Capture
 * (several views), and its refusals. Writes OUT.dcm and the frames' raw
 * RGB bytes to OUT.rgb; tests/client/test_dicom.py validates the file with
 * dcmdump, dciodvfy and pydicom and compares the pixels with OUT.rgb.
 *
 * usage: test_dicom_encode OUT FRAMES WIDTH HEIGHT
 * exit 0 when written and every refusal was refused, 1 otherwise. */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "dicom.h"

static int write_file(const char *path, const void *buf, size_t len)
{
        FILE *f = fopen(path, "wb");
        int ok = f && fwrite(buf, 1, len, f) == len;

        if (f && fclose(f) != 0)
                ok = 0;
        if (!ok)
                fprintf(stderr, "%s: %s\n", path, strerror(errno));
        return ok ? 0 : -1;
}

/* Bad images are refused with a message, nothing encoded. */
static int check_refusals(const struct dicom_sc *good)
{
        struct dicom_sc bad[4];
        int fails = 0;

        for (int i = 0; i < 4; i++)
                bad[i] = *good;
        bad[0].n_frames = 0;
        bad[1].n_frames = DICOM_MAX_FRAMES + 1;
        bad[2].width = 70000;
        bad[3].patient_id = NULL;
        for (int i = 0; i < 4; i++) {
                struct core_error err = { 0 };
                void *buf = NULL;
                size_t len = 0;

                if (dicom_sc_encode(&bad[i], &buf, &len, NULL, &err) == 0 || !err.msg[0] || buf) {
                        fprintf(stderr, "FAIL: bad image %d was encoded (or gave no message)\n", i);
                        free(buf);
                        fails++;
                } else {
                        printf("refused %d: %s\n", i, err.msg);
                }
        }
        return fails;
}

int main(int argc, char **argv)
{
        struct core_error err = { 0 };
        struct dicom_ids ids;
        struct dicom_sc sc = { 0 };
        char path[4096];
        uint8_t *rgb;
        size_t n, len = 0;
        void *buf = NULL;
        int fails;

        if (argc != 5) {
                fprintf(stderr, "usage: test_dicom_encode OUT FRAMES WIDTH HEIGHT\n");
                return 2;
        }
        sc.n_frames = (uint32_t)atoi(argv[2]);
        sc.width = (uint32_t)atoi(argv[3]);
        sc.height = (uint32_t)atoi(argv[4]);
        n = (size_t)sc.width * sc.height * 3 * sc.n_frames;
        rgb = malloc(n);
        if (!rgb)
                return 1;
        /* A different pattern in every frame and channel. */
        for (size_t i = 0; i < n; i++)
                rgb[i] = (uint8_t)((i * 7 + i / (3 * sc.width) * 13 + i / (n / sc.n_frames) * 61) & 255);
        sc.rgb = rgb;
        sc.patient_id = "MF-0001";
        sc.patient_name = "Test^Multi^Frame";
        sc.series_description = "brdfd orbit test";
        sc.comments = "test_dicom_encode";
        sc.software = "test_dicom_encode";
        sc.burned_in_annotation = true;
        fails = check_refusals(&sc);
        if (dicom_sc_encode(&sc, &buf, &len, &ids, &err) < 0) {
                fprintf(stderr, "FAIL: %s\n", err.msg);
                free(rgb);
                return 1;
        }
        snprintf(path, sizeof(path), "%s.dcm", argv[1]);
        if (write_file(path, buf, len) < 0)
                fails++;
        snprintf(path, sizeof(path), "%s.rgb", argv[1]);
        if (write_file(path, rgb, n) < 0)
                fails++;
        printf("%s %s %s\n", ids.sop_class_uid, ids.study_uid, ids.sop_uid);
        free(buf);
        free(rgb);
        return fails ? 1 : 0;
}
