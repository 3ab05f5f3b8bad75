// DICOM Secondary Capture and C-STORE through DCMTK (client/dicom.h).
//
// The only C++ in brdfctl: DCMTK encodes and sends, this file only says
// which attributes go in (PS3.3 A.8.1 Secondary Capture Image IOD, A.8.5
// Multi-frame True Color SC Image IOD) and turns DCMTK's conditions into
// the errno + message convention of the C code. No exception leaves it.
#include "dicom.h"

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <string>
#include <vector>

#include <unistd.h>

#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dctk.h>
#include <dcmtk/dcmdata/dcostrmb.h>
#include <dcmtk/dcmdata/dcuid.h>
#include <dcmtk/dcmnet/assoc.h>
#include <dcmtk/dcmnet/dcmtrans.h>
#include <dcmtk/dcmnet/dimse.h>
#include <dcmtk/dcmnet/dul.h>
#include <dcmtk/oflog/oflog.h>

namespace {

// DCMTK logs warnings to stderr on its own; brdfctl says what failed itself.
void quiet_dcmtk()
{
        static bool done;

        if (!done) {
                OFLog::configure(OFLogger::FATAL_LOG_LEVEL);
                done = true;
        }
}

int need_dictionary(struct core_error *err)
{
        quiet_dcmtk();
        if (!dcmDataDict.isDictionaryLoaded())
                return core_error_set(err, -ENOENT,
                                      "DCMTK's data dictionary is not loaded (dicom.dic of the Debian package libdcmtk17; DCMDICTPATH overrides its path)");
        return 0;
}

// The attributes copied from a reference file: patient, study, and what
// says how their text is encoded (PS3.3 C.7.1.1, C.7.2.1, C.7.2.2).
const DcmTagKey copied_tags[] = {
        DCM_SpecificCharacterSet, DCM_PatientName, DCM_PatientID, DCM_IssuerOfPatientID,
        DCM_PatientBirthDate, DCM_PatientSex, DCM_OtherPatientIDsSequence, DCM_PatientAge,
        DCM_PatientSize, DCM_PatientWeight, DCM_StudyInstanceUID, DCM_StudyDate, DCM_StudyTime,
        DCM_StudyID, DCM_AccessionNumber, DCM_ReferringPhysicianName, DCM_StudyDescription,
};

// Type 2 attributes of the IOD's modules: present, empty when unknown.
const DcmTagKey type2_tags[] = {
        DCM_PatientName, DCM_PatientID, DCM_PatientBirthDate, DCM_PatientSex, DCM_StudyDate,
        DCM_StudyTime, DCM_ReferringPhysicianName, DCM_StudyID, DCM_AccessionNumber, DCM_SeriesNumber,
        DCM_Laterality, DCM_Manufacturer, DCM_InstanceNumber, DCM_PatientOrientation,
};

int cond_error(struct core_error *err, int code, const char *what, const OFCondition &c)
{
        return core_error_set(err, code, "%s: %s", what, c.text());
}

int load_like(const char *path, DcmFileFormat &ff, struct core_error *err)
{
        OFString id, study;
        OFCondition c;
        int r = need_dictionary(err);

        if (r < 0)
                return r;
        c = ff.loadFile(path);
        if (c.bad())
                return core_error_set(err, access(path, R_OK) < 0 ? -errno : -EBADMSG,
                                      "--dicom-like %s: not a readable DICOM file: %s", path, c.text());
        DcmDataset *ds = ff.getDataset();
        if (ds->findAndGetOFString(DCM_PatientID, id).bad() || id.empty())
                return core_error_set(err, -EBADMSG, "--dicom-like %s: has no PatientID to copy", path);
        if (ds->findAndGetOFString(DCM_StudyInstanceUID, study).bad() || study.empty())
                return core_error_set(err, -EBADMSG, "--dicom-like %s: has no StudyInstanceUID to copy", path);
        return 0;
}

bool has_8bit(const char *s)
{
        for (; s && *s; s++)
                if ((unsigned char)*s >= 0x80)
                        return true;
        return false;
}

// DA and TM of now, local time as the PACS's users read it.
void now_da_tm(char da[9], char tm[7])
{
        time_t t = time(nullptr);
        struct tm lt;

        localtime_r(&t, &lt);
        strftime(da, 9, "%Y%m%d", &lt);
        strftime(tm, 7, "%H%M%S", &lt);
}

int put(DcmDataset *ds, const DcmTagKey &k, const char *v, struct core_error *err)
{
        OFCondition c = ds->putAndInsertString(k, v ? v : "");

        if (c.bad())
                return core_error_set(err, -EINVAL, "DICOM attribute %s: %s", DcmTag(k).getTagName(), c.text());
        return 0;
}

int fill_patient_study(DcmDataset *ds, const struct dicom_sc *sc, struct core_error *err)
{
        if (sc->like) {
                DcmFileFormat ref;
                int r = load_like(sc->like, ref, err);

                if (r < 0)
                        return r;
                for (const DcmTagKey &k : copied_tags)
                        ref.getDataset()->findAndInsertCopyOfElement(k, ds); // from ref to ds
                return 0;
        }
        if (!sc->patient_id || !sc->patient_id[0])
                return core_error_set(err, -EINVAL, "a DICOM image needs a patient: give --patient-id or --dicom-like");
        char uid[DICOM_UID_MAX], da[9], tm[7];

        now_da_tm(da, tm);
        if (has_8bit(sc->patient_name) && put(ds, DCM_SpecificCharacterSet, "ISO_IR 192", err) < 0)
                return err->code;
        if (put(ds, DCM_PatientID, sc->patient_id, err) < 0 || put(ds, DCM_PatientName, sc->patient_name, err) < 0 ||
            put(ds, DCM_StudyInstanceUID, dcmGenerateUniqueIdentifier(uid, SITE_STUDY_UID_ROOT), err) < 0 ||
            put(ds, DCM_StudyDate, da, err) < 0 || put(ds, DCM_StudyTime, tm, err) < 0)
                return err->code;
        return 0;
}

int fill_series_image(DcmDataset *ds, const struct dicom_sc *sc, struct dicom_ids *ids, struct core_error *err)
{
        bool multi = sc->n_frames > 1;
        std::string desc = sc->series_description ? sc->series_description : "";
        char da[9], tm[7], frames[16];

        now_da_tm(da, tm);
        if (desc.size() > DICOM_LO_MAX)
                desc.resize(DICOM_LO_MAX);
        snprintf(ids->sop_class_uid, sizeof(ids->sop_class_uid), "%s",
                 multi ? UID_MultiframeTrueColorSecondaryCaptureImageStorage : UID_SecondaryCaptureImageStorage);
        dcmGenerateUniqueIdentifier(ids->series_uid, SITE_SERIES_UID_ROOT);
        dcmGenerateUniqueIdentifier(ids->sop_uid, SITE_INSTANCE_UID_ROOT);
        snprintf(frames, sizeof(frames), "%u", sc->n_frames);
        if (put(ds, DCM_SOPClassUID, ids->sop_class_uid, err) < 0 || put(ds, DCM_SOPInstanceUID, ids->sop_uid, err) < 0 ||
            put(ds, DCM_SeriesInstanceUID, ids->series_uid, err) < 0 ||
            // OT: "other"; the SC Equipment module's ConversionType WSD:
            // made on a workstation.
            put(ds, DCM_Modality, "OT", err) < 0 || put(ds, DCM_ConversionType, "WSD", err) < 0 ||
            put(ds, DCM_SeriesDescription, desc.c_str(), err) < 0 || put(ds, DCM_SeriesNumber, "", err) < 0 ||
            put(ds, DCM_InstanceNumber, "1", err) < 0 ||
            put(ds, DCM_ImageType, "DERIVED\\SECONDARY", err) < 0 ||
            put(ds, DCM_BurnedInAnnotation, sc->burned_in_annotation ? "YES" : "NO", err) < 0 ||
            put(ds, DCM_ContentDate, da, err) < 0 || put(ds, DCM_ContentTime, tm, err) < 0 ||
            put(ds, DCM_DateOfSecondaryCapture, da, err) < 0 || put(ds, DCM_TimeOfSecondaryCapture, tm, err) < 0 ||
            put(ds, DCM_Manufacturer, "brdfd", err) < 0 ||
            put(ds, DCM_SecondaryCaptureDeviceManufacturer, "brdfd", err) < 0 ||
            put(ds, DCM_SecondaryCaptureDeviceSoftwareVersions, sc->software, err) < 0 ||
            put(ds, DCM_SoftwareVersions, sc->software, err) < 0)
                return err->code;
        if (sc->comments && sc->comments[0] && put(ds, DCM_ImageComments, sc->comments, err) < 0)
                return err->code;
        if (multi && (put(ds, DCM_NumberOfFrames, frames, err) < 0 ||
                      // Frames are views (an orbit), not times: the
                      // increment is the frame's number.
                      ds->putAndInsertTagKey(DCM_FrameIncrementPointer, DCM_FrameLabelVector).bad()))
                return err->code ? err->code : core_error_set(err, -EINVAL, "DICOM FrameIncrementPointer");
        if (multi) {
                std::string labels;

                for (uint32_t i = 0; i < sc->n_frames; i++)
                        labels += (i ? "\\" : "") + std::string("view ") + std::to_string(i + 1);
                if (put(ds, DCM_FrameLabelVector, labels.c_str(), err) < 0)
                        return err->code;
        }
        return 0;
}

int fill_pixels(DcmDataset *ds, const struct dicom_sc *sc, struct core_error *err)
{
        size_t n = (size_t)sc->width * sc->height * 3 * sc->n_frames;

        if (ds->putAndInsertUint16(DCM_SamplesPerPixel, 3).bad() ||
            put(ds, DCM_PhotometricInterpretation, "RGB", err) < 0 ||
            ds->putAndInsertUint16(DCM_PlanarConfiguration, 0).bad() ||
            ds->putAndInsertUint16(DCM_Rows, (Uint16)sc->height).bad() ||
            ds->putAndInsertUint16(DCM_Columns, (Uint16)sc->width).bad() ||
            ds->putAndInsertUint16(DCM_BitsAllocated, 8).bad() || ds->putAndInsertUint16(DCM_BitsStored, 8).bad() ||
            ds->putAndInsertUint16(DCM_HighBit, 7).bad() || ds->putAndInsertUint16(DCM_PixelRepresentation, 0).bad())
                return err->code ? err->code : core_error_set(err, -EINVAL, "DICOM image pixel module");
        if (ds->putAndInsertUint8Array(DCM_PixelData, sc->rgb, (unsigned long)n).bad())
                return core_error_set(err, -ENOMEM, "DICOM pixel data: out of memory");
        return 0;
}

int encode_file(DcmFileFormat &ff, std::vector<unsigned char> &out, struct core_error *err)
{
        std::vector<unsigned char> chunk(1 << 20);
        DcmOutputBufferStream os(chunk.data(), chunk.size());
        OFCondition c;

        ff.transferInit();
        do {
                void *p = nullptr;
                offile_off_t len = 0;

                c = ff.write(os, EXS_LittleEndianExplicit, EET_ExplicitLength, nullptr);
                if (c.bad() && c != EC_StreamNotifyClient)
                        break;
                // The stream hands its buffer back whenever it is full.
                os.flushBuffer(p, len);
                out.insert(out.end(), (unsigned char *)p, (unsigned char *)p + len);
        } while (c == EC_StreamNotifyClient);
        ff.transferEnd();
        if (c.bad())
                return cond_error(err, -EIO, "DICOM encoding", c);
        return 0;
}

int sc_encode(const struct dicom_sc *sc, void **ret_buf, size_t *ret_len, struct dicom_ids *ret_ids,
              struct core_error *err)
{
        struct dicom_ids ids;
        std::vector<unsigned char> out;
        DcmFileFormat ff;
        DcmDataset *ds = ff.getDataset();
        OFString s;
        int r = need_dictionary(err);

        if (r < 0)
                return r;
        if (!sc->rgb || sc->width == 0 || sc->height == 0 || sc->width > 65535 || sc->height > 65535 ||
            sc->n_frames == 0 || sc->n_frames > DICOM_MAX_FRAMES)
                return core_error_set(err, -EINVAL,
                                      "DICOM image: %ux%u, %u frames: rows and columns must be 1..65535, frames 1..%u",
                                      sc->width, sc->height, sc->n_frames, DICOM_MAX_FRAMES);
        // 32-bit value length of the pixel data.
        if ((uint64_t)sc->width * sc->height * 3 * sc->n_frames > 0xFFFFFFF0u)
                return core_error_set(err, -EFBIG, "DICOM image: %u frames of %ux%u exceed 4 GiB of pixel data",
                                      sc->n_frames, sc->width, sc->height);
        memset(&ids, 0, sizeof(ids));
        if ((r = fill_patient_study(ds, sc, err)) < 0 || (r = fill_series_image(ds, sc, &ids, err)) < 0 ||
            (r = fill_pixels(ds, sc, err)) < 0)
                return r;
        for (const DcmTagKey &k : type2_tags)
                if (!ds->tagExists(k))
                        ds->insertEmptyElement(k);
        if ((r = encode_file(ff, out, err)) < 0)
                return r;
        void *buf = malloc(out.size());

        if (!buf)
                return core_error_set(err, -ENOMEM, "DICOM: out of memory");
        memcpy(buf, out.data(), out.size());
        ds->findAndGetOFString(DCM_PatientID, s);
        snprintf(ids.patient_id, sizeof(ids.patient_id), "%s", s.c_str());
        ds->findAndGetOFString(DCM_StudyInstanceUID, s);
        snprintf(ids.study_uid, sizeof(ids.study_uid), "%s", s.c_str());
        *ret_buf = buf;
        *ret_len = out.size();
        if (ret_ids)
                *ret_ids = ids;
        return 0;
}

// --- C-STORE ------------------------------------------------------------------

struct assoc_guard {
        T_ASC_Network *net = nullptr;
        T_ASC_Parameters *params = nullptr; // owned by assoc once requested
        T_ASC_Association *assoc = nullptr;

        ~assoc_guard()
        {
                if (assoc) {
                        ASC_abortAssociation(assoc);
                        ASC_destroyAssociation(&assoc);
                } else if (params) {
                        ASC_destroyAssociationParameters(&params);
                }
                if (net)
                        ASC_dropNetwork(&net);
        }
};

int fail(enum dicom_send_failure *why, enum dicom_send_failure kind, int r)
{
        *why = kind;
        return r;
}

int reject_error(T_ASC_Parameters *params, const struct dicom_peer *p, enum dicom_send_failure *why,
                 struct core_error *err)
{
        T_ASC_RejectParameters rej;
        OFString text;

        ASC_getRejectParameters(params, &rej);
        ASC_printRejectParameters(text, &rej);
        // Flatten DCMTK's multi-line description for one error line.
        for (char &ch : text)
                if (ch == '\n')
                        ch = ' ';
        if (rej.reason == ASC_REASON_SU_CALLEDAETITLENOTRECOGNIZED)
                return fail(why, DICOM_SEND_FAILED_AE_TITLE,
                            core_error_set(err, -EACCES,
                                           "%s:%u rejected the association: called AE title \"%s\" not recognised (%s)",
                                           p->host, p->port, p->called_aet, text.c_str()));
        if (rej.reason == ASC_REASON_SU_CALLINGAETITLENOTRECOGNIZED)
                return fail(why, DICOM_SEND_FAILED_AE_TITLE,
                            core_error_set(err, -EACCES,
                                           "%s:%u rejected the association: our (calling) AE title \"%s\" not recognised: the PACS must know it (%s)",
                                           p->host, p->port, p->aet, text.c_str()));
        return fail(why, DICOM_SEND_FAILED_REJECTED,
                    core_error_set(err, -ECONNREFUSED, "%s:%u rejected the association: %s", p->host, p->port,
                                   text.c_str()));
}

int associate(assoc_guard &g, const char *sop_class, const struct dicom_peer *p, enum dicom_send_failure *why,
              struct core_error *err)
{
        const char *xfers[] = { UID_LittleEndianExplicitTransferSyntax, UID_LittleEndianImplicitTransferSyntax };
        char self[256] = "localhost", peer[300];
        int timeout = (int)p->timeout_s;
        OFCondition c;

        // The TCP connect, every read and write, and the association are
        // bounded: a PACS that accepts and says nothing costs timeout_s.
        dcmConnectionTimeout.set(timeout);
        dcmSocketSendTimeout.set(timeout);
        dcmSocketReceiveTimeout.set(timeout);
        c = ASC_initializeNetwork(NET_REQUESTOR, 0, timeout, &g.net);
        if (c.bad())
                return fail(why, DICOM_SEND_FAILED_NETWORK, cond_error(err, -EIO, "DICOM network", c));
        c = ASC_createAssociationParameters(&g.params, ASC_DEFAULTMAXPDU);
        if (c.bad())
                return fail(why, DICOM_SEND_FAILED_NETWORK, cond_error(err, -ENOMEM, "DICOM association", c));
        gethostname(self, sizeof(self) - 1);
        snprintf(peer, sizeof(peer), "%s:%u", p->host, p->port);
        ASC_setAPTitles(g.params, p->aet, p->called_aet, nullptr);
        ASC_setPresentationAddresses(g.params, self, peer);
        c = ASC_addPresentationContext(g.params, 1, sop_class, xfers, 2);
        if (c.bad())
                return fail(why, DICOM_SEND_FAILED_NETWORK, cond_error(err, -EINVAL, "DICOM presentation context", c));
        c = ASC_requestAssociation(g.net, g.params, &g.assoc, nullptr, nullptr, DUL_NOBLOCK, timeout);
        if (c == DUL_ASSOCIATIONREJECTED) {
                int r = reject_error(g.params, p, why, err);

                if (g.assoc) {
                        ASC_destroyAssociation(&g.assoc); // and the parameters it holds
                        g.params = nullptr;
                }
                return r;
        }
        if (c.bad()) {
                if (g.assoc) {
                        ASC_destroyAssociation(&g.assoc);
                        g.params = nullptr;
                }
                return fail(why, DICOM_SEND_FAILED_NETWORK,
                            core_error_set(err, -ETIMEDOUT,
                                           "%s: no DICOM association (within %u s, called AE title \"%s\"): %s", peer,
                                           p->timeout_s, p->called_aet, c.text()));
        }
        g.params = nullptr;
        return 0;
}

int store(assoc_guard &g, DcmDataset *ds, struct dicom_send_result *res, const struct dicom_peer *p,
          enum dicom_send_failure *why, struct core_error *err)
{
        T_ASC_PresentationContextID pc = ASC_findAcceptedPresentationContextID(g.assoc, res->ids.sop_class_uid);
        T_DIMSE_C_StoreRQ req;
        T_DIMSE_C_StoreRSP rsp;
        DcmDataset *detail = nullptr;
        OFCondition c;

        if (pc == 0)
                return fail(why, DICOM_SEND_FAILED_STORE,
                            core_error_set(err, -EPROTONOSUPPORT, "%s:%u (%s) does not accept %s (SOP class %s)", p->host,
                                           p->port, p->called_aet,
                                           dcmFindNameOfUID(res->ids.sop_class_uid, "this SOP class"),
                                           res->ids.sop_class_uid));
        memset(&req, 0, sizeof(req));
        memset(&rsp, 0, sizeof(rsp));
        req.MessageID = g.assoc->nextMsgID++;
        OFStandard::strlcpy(req.AffectedSOPClassUID, res->ids.sop_class_uid, sizeof(req.AffectedSOPClassUID));
        OFStandard::strlcpy(req.AffectedSOPInstanceUID, res->ids.sop_uid, sizeof(req.AffectedSOPInstanceUID));
        req.DataSetType = DIMSE_DATASET_PRESENT;
        req.Priority = DIMSE_PRIORITY_MEDIUM;
        c = DIMSE_storeUser(g.assoc, pc, &req, nullptr, ds, nullptr, nullptr, DIMSE_NONBLOCKING, (int)p->timeout_s, &rsp,
                            &detail);
        delete detail;
        // Orthanc, for one, aborts instead of answering when the calling
        // AE title may not store: the PACS's decision, not the network's.
        if (c == DUL_PEERABORTEDASSOCIATION)
                return fail(why, DICOM_SEND_FAILED_STORE,
                            core_error_set(err, -EREMOTEIO,
                                           "%s:%u (%s) aborted the association instead of storing the image: may our AE title \"%s\" store there?",
                                           p->host, p->port, p->called_aet, p->aet));
        if (c.bad())
                return fail(why, DICOM_SEND_FAILED_NETWORK,
                            core_error_set(err, -ETIMEDOUT, "%s:%u: C-STORE got no answer (within %u s): %s", p->host,
                                           p->port, p->timeout_s, c.text()));
        // 0000 success; Bxxx warnings (coerced, elements discarded, not
        // matching the SOP class): stored all the same.
        if (rsp.DimseStatus != STATUS_Success && (rsp.DimseStatus & 0xF000) != 0xB000)
                return fail(why, DICOM_SEND_FAILED_STORE,
                            core_error_set(err, -EREMOTEIO, "%s:%u (%s) refused to store the image: C-STORE status 0x%04x%s",
                                           p->host, p->port, p->called_aet, rsp.DimseStatus,
                                           (rsp.DimseStatus & 0xFF00) == 0xA700 ? " (out of resources: the PACS is full)" : ""));
        res->status = rsp.DimseStatus;
        return 0;
}

int send_file(const char *path, const struct dicom_peer *p, struct dicom_send_result *ret,
              enum dicom_send_failure *why, struct core_error *err)
{
        struct dicom_send_result res;
        DcmFileFormat ff;
        OFString s;
        OFCondition c;
        assoc_guard g;
        int r = need_dictionary(err);

        *why = DICOM_SEND_FAILED_FILE;
        if (r < 0)
                return r;
        memset(&res, 0, sizeof(res));
        c = ff.loadFile(path);
        if (c.bad())
                return core_error_set(err, access(path, R_OK) < 0 ? -errno : -EBADMSG, "%s: not a readable DICOM file: %s",
                                      path, c.text());
        DcmDataset *ds = ff.getDataset();
        if (ds->findAndGetOFString(DCM_SOPClassUID, s).bad() || s.empty())
                return core_error_set(err, -EBADMSG, "%s: has no SOPClassUID: not an image that can be stored", path);
        snprintf(res.ids.sop_class_uid, sizeof(res.ids.sop_class_uid), "%s", s.c_str());
        if (ds->findAndGetOFString(DCM_SOPInstanceUID, s).bad() || s.empty())
                return core_error_set(err, -EBADMSG, "%s: has no SOPInstanceUID", path);
        snprintf(res.ids.sop_uid, sizeof(res.ids.sop_uid), "%s", s.c_str());
        if (ds->findAndGetOFString(DCM_PatientID, s).good())
                snprintf(res.ids.patient_id, sizeof(res.ids.patient_id), "%s", s.c_str());
        if (ds->findAndGetOFString(DCM_StudyInstanceUID, s).good())
                snprintf(res.ids.study_uid, sizeof(res.ids.study_uid), "%s", s.c_str());
        if (ds->findAndGetOFString(DCM_SeriesInstanceUID, s).good())
                snprintf(res.ids.series_uid, sizeof(res.ids.series_uid), "%s", s.c_str());
        if ((r = associate(g, res.ids.sop_class_uid, p, why, err)) < 0 || (r = store(g, ds, &res, p, why, err)) < 0)
                return r;
        // Stored: a release that fails changes nothing for the image.
        if (ASC_releaseAssociation(g.assoc).good()) {
                ASC_destroyAssociation(&g.assoc);
                g.assoc = nullptr;
        }
        *why = DICOM_SEND_FAILED_NONE;
        *ret = res;
        return 0;
}

} // namespace

extern "C" int dicom_check_lo(const char *what, const char *value, size_t max, struct core_error *err)
{
        size_t n = strlen(value);

        if (n > max)
                return core_error_set(err, -EINVAL, "%s: at most %zu characters, got %zu", what, max, n);
        for (const char *s = value; *s; s++)
                if ((unsigned char)*s < 0x20 || *s == '\\' || *s == 0x7f)
                        return core_error_set(err, -EINVAL, "%s: no backslash or control character allowed (got \"%s\")",
                                              what, value);
        return 0;
}

extern "C" int dicom_check_like(const char *path, struct core_error *err)
{
        try {
                DcmFileFormat ff;

                return load_like(path, ff, err);
        } catch (...) {
                return core_error_set(err, -ENOMEM, "--dicom-like %s: out of memory", path);
        }
}

extern "C" int dicom_sc_encode(const struct dicom_sc *sc, void **ret_buf, size_t *ret_len, struct dicom_ids *ret_ids,
                               struct core_error *err)
{
        try {
                return sc_encode(sc, ret_buf, ret_len, ret_ids, err);
        } catch (...) {
                return core_error_set(err, -ENOMEM, "DICOM encoding: out of memory");
        }
}

extern "C" int dicom_send(const char *path, const struct dicom_peer *peer, struct dicom_send_result *ret,
                          enum dicom_send_failure *ret_why, struct core_error *err)
{
        try {
                return send_file(path, peer, ret, ret_why, err);
        } catch (...) {
                *ret_why = DICOM_SEND_FAILED_NETWORK;
                return core_error_set(err, -ENOMEM, "DICOM send: out of memory");
        }
}

#ifdef BRDFCTL_MODULE
extern "C" __attribute__((visibility("default"))) const struct dicom_module brdfctl_dicom_module = {
        dicom_check_lo, dicom_check_like, dicom_sc_encode, dicom_send,
};
#endif
