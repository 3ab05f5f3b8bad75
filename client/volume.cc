// Volumes to surfaces with VTK (client/volume.h): the only C++ of brdfctl,
// behind a C interface. VTK does the reading and the surface extraction;
// this file only wires the pipeline, maps voxels to patient space, enforces
// the limits and turns VTK's error events into messages naming the file.
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <future>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include <dirent.h>
#include <strings.h>
#include <sys/stat.h>
#include <unistd.h>

#include <vtkCallbackCommand.h>
#include <vtkCellArray.h>
#include <vtkCommand.h>
#include <vtkDICOMImageReader.h>
#include <vtkDataArray.h>
#include <vtkDiscreteFlyingEdges3D.h>
#include <vtkFlyingEdges3D.h>
#include <vtkImageData.h>
#include <vtkImageReader2.h>
#include <vtkInformation.h>
#include <vtkMatrix4x4.h>
#include <vtkNIFTIImageHeader.h>
#include <vtkNIFTIImageReader.h>
#include <vtkNew.h>
#include <vtkNrrdReader.h>
#include <vtkOutputWindow.h>
#include <vtkPointData.h>
#include <vtkPoints.h>
#include <vtkPolyData.h>
#include <vtkPolyDataNormals.h>
#include <vtkQuadricDecimation.h>
#include <vtkSmartPointer.h>
#include <vtkStreamingDemandDrivenPipeline.h>
#include <vtkTransform.h>
#include <vtkTransformPolyDataFilter.h>
#include <vtkTriangleFilter.h>
#include <vtkWindowedSincPolyDataFilter.h>

#include "DICOMAppHelper.h"
#include "DICOMParser.h"

extern "C" {
#include "mesh.h"
#include "volume.h"
}

namespace {

bool g_progress;

// A failure inside the worker: errno and message, reported by the caller.
struct failure {
        int code;
        std::string msg;
};

// Collects the text of VTK error events of one algorithm (VTK reports read
// errors such as a truncated gzip stream only this way) and drives
// progress and cancellation.
struct watch {
        std::string errors;
        std::atomic<double> *progress;
        std::atomic<bool> *abort;
};

void on_event(vtkObject *caller, unsigned long event, void *client, void *call)
{
        auto *w = static_cast<watch *>(client);

        if (event == vtkCommand::ErrorEvent && call) {
                std::string m = static_cast<const char *>(call);
                // VTK's messages start with "ERROR: In file.cxx, line N\nvtkX (0x...): ";
                // keep what follows the last ": " of the first line with the class.
                size_t p = m.find("): ");
                if (p != std::string::npos)
                        m = m.substr(p + 3);
                while (!m.empty() && (m.back() == '\n' || m.back() == ' '))
                        m.pop_back();
                if (w->errors.empty())
                        w->errors = m;
        } else if (event == vtkCommand::ProgressEvent && call) {
                w->progress->store(*static_cast<double *>(call));
                if (w->abort->load())
                        static_cast<vtkAlgorithm *>(caller)->SetAbortExecute(1);
        }
}

void observe(vtkAlgorithm *a, watch *w)
{
        vtkNew<vtkCallbackCommand> cb;
        cb->SetCallback(on_event);
        cb->SetClientData(w);
        a->AddObserver(vtkCommand::ErrorEvent, cb);
        a->AddObserver(vtkCommand::WarningEvent, cb);
        a->AddObserver(vtkCommand::ProgressEvent, cb);
}

bool ends_with(const std::string &s, const char *suffix)
{
        size_t n = strlen(suffix);
        if (s.size() < n)
                return false;
        return strcasecmp(s.c_str() + s.size() - n, suffix) == 0;
}

// 4x4 row-major affine: patient (LPS) millimetres from VTK data coordinates
// (origin + index * spacing, as the reader set them).
struct affine {
        double m[16];
};

affine identity()
{
        affine a{};
        a.m[0] = a.m[5] = a.m[10] = a.m[15] = 1.0;
        return a;
}

// The NRRD header's own geometry: VTK 9.1's vtkNrrdReader keeps only the
// lengths of the "space directions" (its image has no direction matrix),
// so the directions and the space are read here from the header text.
// Returns the affine from index space to LPS.
failure nrrd_geometry(const std::string &path, affine *ijk_to_lps)
{
        std::ifstream f(path, std::ios::binary);
        std::string line, space;
        double dir[3][3] = { { 1, 0, 0 }, { 0, 1, 0 }, { 0, 0, 1 } }, org[3] = { 0, 0, 0 };
        bool have_dirs = false;
        size_t read = 0;

        if (!f)
                return { -errno, path + ": " + strerror(errno) };
        std::getline(f, line);
        if (line.compare(0, 4, "NRRD") != 0)
                return { -EINVAL, path + ": not a NRRD file (no NRRD magic)" };
        while (std::getline(f, line) && !line.empty() && (read += line.size()) < (1u << 20)) {
                if (line[0] == '#')
                        continue;
                size_t c = line.find(':');
                if (c == std::string::npos)
                        continue;
                std::string key = line.substr(0, c), val = line.substr(c + 1);
                if (key == "space") {
                        size_t b = val.find_first_not_of(' ');
                        space = b == std::string::npos ? "" : val.substr(b);
                } else if (key == "space directions") {
                        if (sscanf(val.c_str(), " (%lf,%lf,%lf) (%lf,%lf,%lf) (%lf,%lf,%lf)", &dir[0][0], &dir[0][1],
                                   &dir[0][2], &dir[1][0], &dir[1][1], &dir[1][2], &dir[2][0], &dir[2][1],
                                   &dir[2][2]) != 9)
                                return { -EINVAL, path + ": space directions: expected three vectors (x,y,z) of a 3-D volume, got \"" + val + "\"" };
                        have_dirs = true;
                } else if (key == "space origin") {
                        if (sscanf(val.c_str(), " (%lf,%lf,%lf)", &org[0], &org[1], &org[2]) != 3)
                                return { -EINVAL, path + ": space origin: expected (x,y,z), got \"" + val + "\"" };
                } else if (key == "spacings" && !have_dirs) {
                        double s[3];
                        if (sscanf(val.c_str(), " %lf %lf %lf", &s[0], &s[1], &s[2]) == 3)
                                for (int k = 0; k < 3; k++)
                                        dir[k][0] = dir[k][1] = dir[k][2] = 0, dir[k][k] = s[k];
                }
        }
        // Sign of each axis relative to LPS.
        double sign[3] = { 1, 1, 1 };
        if (space.empty() || space == "left-posterior-superior" || space == "LPS")
                ;
        else if (space == "right-anterior-superior" || space == "RAS")
                sign[0] = sign[1] = -1;
        else if (space == "left-anterior-superior" || space == "LAS")
                sign[1] = -1;
        else
                return { -EINVAL, path + ": space \"" + space +
                                          "\" is not a patient space (left-posterior-superior, right-anterior-superior or left-anterior-superior)" };
        affine a = identity();
        for (int r = 0; r < 3; r++) {
                for (int c = 0; c < 3; c++)
                        a.m[4 * r + c] = sign[r] * dir[c][r]; // column c: direction of axis c
                a.m[4 * r + 3] = sign[r] * org[r];
        }
        *ijk_to_lps = a;
        return { 0, "" };
}

struct volume_in {
        vtkSmartPointer<vtkImageData> image;
        affine data_to_lps; // from VTK data coordinates
        std::string format;
};

// Header first: dimensions, components and voxel count are checked before
// any voxel is read (a header may declare terabytes).
failure check_information(vtkImageReader2 *reader, watch *w, const std::string &path, uint64_t max_voxels)
{
        reader->UpdateInformation();
        if (!w->errors.empty())
                return { -EINVAL, path + ": " + w->errors };
        vtkInformation *info = reader->GetOutputInformation(0);
        int ext[6];
        info->Get(vtkStreamingDemandDrivenPipeline::WHOLE_EXTENT(), ext);
        uint64_t d[3];
        for (int k = 0; k < 3; k++)
                d[k] = ext[2 * k + 1] >= ext[2 * k] ? (uint64_t)(ext[2 * k + 1] - ext[2 * k] + 1) : 0;
        char buf[256];
        if (d[0] < 2 || d[1] < 2 || d[2] < 2) {
                snprintf(buf, sizeof(buf), ": %llu x %llu x %llu voxels: a volume needs at least 2 in each dimension",
                         (unsigned long long)d[0], (unsigned long long)d[1], (unsigned long long)d[2]);
                return { -EINVAL, path + buf };
        }
        if (d[0] * d[1] > max_voxels || d[0] * d[1] * d[2] > max_voxels) {
                snprintf(buf, sizeof(buf), ": %llu x %llu x %llu voxels, more than the limit of %llu",
                         (unsigned long long)d[0], (unsigned long long)d[1], (unsigned long long)d[2],
                         (unsigned long long)max_voxels);
                return { -E2BIG, path + buf };
        }
        int comps = reader->GetNumberOfScalarComponents();
        if (comps != 1) {
                snprintf(buf, sizeof(buf), ": %d values per voxel (a time series or vector image): a label map or scan has one",
                         comps);
                return { -EINVAL, path + buf };
        }
        return { 0, "" };
}

failure read_data(vtkImageReader2 *reader, watch *w, const std::string &path, volume_in *v)
{
        reader->Update();
        if (w->abort->load())
                return { -ECANCELED, path + ": cancelled" };
        if (!w->errors.empty())
                return { -EINVAL, path + ": " + w->errors };
        v->image = reader->GetOutput();
        if (!v->image || !v->image->GetPointData()->GetScalars())
                return { -EINVAL, path + ": no voxel data read" };
        return { 0, "" };
}

failure read_nifti(const std::string &path, watch *w, uint64_t max_voxels, volume_in *v)
{
        vtkNew<vtkNIFTIImageReader> reader;
        observe(reader, w);
        reader->SetFileName(path.c_str());
        failure f = check_information(reader, w, path, max_voxels);
        if (f.code == 0) {
                vtkNIFTIImageHeader *h = reader->GetNIFTIHeader();
                if (h->GetDim(0) > 3)
                        for (int k = 4; k <= h->GetDim(0); k++)
                                if (h->GetDim(k) > 1)
                                        return { -EINVAL, path + ": " + std::to_string(h->GetDim(0)) +
                                                                  "-dimensional image (dim[" + std::to_string(k) + "] = " +
                                                                  std::to_string(h->GetDim(k)) + "): a label map or scan has 3" };
        }
        if (f.code == 0)
                f = read_data(reader, w, path, v);
        if (f.code < 0)
                return f;
        // nibabel's choice, NIfTI's intent: the sform when its code is set,
        // else the qform, else voxel sizes only (method 1 of nifti1.h).
        // VTK's matrices map the image's data coordinates to RAS.
        vtkNIFTIImageHeader *h = reader->GetNIFTIHeader();
        vtkMatrix4x4 *m = nullptr;
        if (h->GetSFormCode() > 0)
                m = reader->GetSFormMatrix();
        else if (h->GetQFormCode() > 0)
                m = reader->GetQFormMatrix();
        affine a = identity();
        if (m)
                for (int r = 0; r < 4; r++)
                        for (int c = 0; c < 4; c++)
                                a.m[4 * r + c] = m->GetElement(r, c);
        // RAS -> LPS
        for (int c = 0; c < 4; c++)
                a.m[c] = -a.m[c], a.m[4 + c] = -a.m[4 + c];
        v->data_to_lps = a;
        v->format = "NIfTI";
        return { 0, "" };
}

failure read_nrrd(const std::string &path, watch *w, uint64_t max_voxels, volume_in *v)
{
        affine ijk;
        failure f = nrrd_geometry(path, &ijk);
        if (f.code < 0)
                return f;
        vtkNew<vtkNrrdReader> reader;
        observe(reader, w);
        reader->SetFileName(path.c_str());
        f = check_information(reader, w, path, max_voxels);
        if (f.code == 0)
                f = read_data(reader, w, path, v);
        if (f.code < 0)
                return f;
        // data = origin + index * spacing  =>  index = (data - origin) / spacing
        double o[3], s[3];
        v->image->GetOrigin(o);
        v->image->GetSpacing(s);
        affine a = identity();
        for (int r = 0; r < 3; r++) {
                double t = ijk.m[4 * r + 3];
                for (int c = 0; c < 3; c++) {
                        a.m[4 * r + c] = ijk.m[4 * r + c] / s[c];
                        t -= a.m[4 * r + c] * o[c];
                }
                a.m[4 * r + 3] = t;
        }
        v->data_to_lps = a;
        v->format = "NRRD";
        return { 0, "" };
}

// One series only: a folder with two is refused (which one was meant?).
failure dicom_series_check(const std::string &dir)
{
        DICOMParser parser;
        DICOMAppHelper helper;
        helper.RegisterCallbacks(&parser);
        helper.RegisterPixelDataCallback(&parser);
        std::vector<std::string> files;
        DIR *d = opendir(dir.c_str());
        if (!d)
                return { -errno, dir + ": " + strerror(errno) };
        while (struct dirent *e = readdir(d)) {
                if (e->d_name[0] == '.')
                        continue;
                std::string p = dir + "/" + e->d_name;
                struct stat st;
                if (stat(p.c_str(), &st) == 0 && S_ISREG(st.st_mode))
                        files.push_back(p);
        }
        closedir(d);
        if (files.empty())
                return { -EINVAL, dir + ": no files in the DICOM folder" };
        for (const auto &p : files)
                if (parser.OpenFile(p.c_str())) {
                        parser.ReadHeader();
                        parser.CloseFile();
                }
        std::vector<std::string> uids;
        helper.GetSeriesUIDs(uids);
        if (uids.empty())
                return { -EINVAL, dir + ": no DICOM image in the folder" };
        if (uids.size() > 1)
                return { -EINVAL, dir + ": " + std::to_string(uids.size()) +
                                          " series in one folder (SeriesInstanceUID " + uids[0] + ", " + uids[1] +
                                          (uids.size() > 2 ? ", ..." : "") + "): give a folder with one series" };
        // vtkDICOMImageReader assumes evenly spaced slices; a gap (a missing
        // slice, a scout image of the same series) would misplace every
        // slice after it, so it is refused.
        std::vector<std::pair<float, std::string>> pos;
        helper.GetImagePositionPatientFilenamePairs(uids[0], pos, true);
        if (pos.size() < 2)
                return { -EINVAL, dir + ": " + std::to_string(pos.size()) + " slice: a volume needs at least 2" };
        double step = pos[1].first - pos[0].first;
        for (size_t i = 1; i < pos.size(); i++) {
                double d = pos[i].first - pos[i - 1].first;
                if (!(std::fabs(d - step) <= 0.01 * std::fabs(step) + 1e-3) || !(std::fabs(step) > 1e-3)) {
                        char buf[160];
                        snprintf(buf, sizeof(buf), ": slices not evenly spaced (%.3f mm, then %.3f mm at ", step, d);
                        return { -EINVAL, dir + buf + pos[i].second + "): a missing or extra slice?" };
                }
        }
        return { 0, "" };
}

failure read_dicom(const std::string &dir, watch *w, uint64_t max_voxels, volume_in *v)
{
        failure f = dicom_series_check(dir);
        if (f.code < 0)
                return f;
        vtkNew<vtkDICOMImageReader> reader;
        observe(reader, w);
        reader->SetDirectoryName(dir.c_str());
        f = check_information(reader, w, dir, max_voxels);
        if (f.code == 0)
                f = read_data(reader, w, dir, v);
        if (f.code < 0)
                return f;
        // vtkDICOMImageReader sorts the slices along the slice normal, puts
        // the first pixel of the first slice at ImagePositionPatient and
        // flips the rows (its image origin is the lower left): row index j
        // of VTK is DICOM row (rows - 1 - j).
        const float *iop = reader->GetImageOrientationPatient();
        const float *ipp = reader->GetImagePositionPatient();
        double o[3], s[3];
        int dims[3];
        v->image->GetOrigin(o);
        v->image->GetSpacing(s);
        v->image->GetDimensions(dims);
        double row[3] = { iop[0], iop[1], iop[2] }, col[3] = { iop[3], iop[4], iop[5] };
        double nrm[3] = { row[1] * col[2] - row[2] * col[1], row[2] * col[0] - row[0] * col[2],
                          row[0] * col[1] - row[1] * col[0] };
        // index (i, j, k) -> ipp + i*sx*row + (rows-1-j)*sy*col + k*sz*nrm,
        // with index * spacing = data - origin.
        affine a = identity();
        for (int r = 0; r < 3; r++) {
                a.m[4 * r + 0] = row[r];
                a.m[4 * r + 1] = -col[r];
                a.m[4 * r + 2] = nrm[r];
                a.m[4 * r + 3] = ipp[r] - o[0] * row[r] + ((dims[1] - 1) * s[1] + o[1]) * col[r] - o[2] * nrm[r];
        }
        v->data_to_lps = a;
        v->format = "DICOM";
        return { 0, "" };
}

template <typename T> failure scan_values(T *p, size_t n, bool labels, const std::string &path, std::set<int64_t> *found)
{
        size_t nan = 0, first = 0;
        for (size_t i = 0; i < n; i++) {
                double x = (double)p[i];
                if (std::isnan(x) || std::isinf(x)) {
                        if (!nan++)
                                first = i;
                        continue;
                }
                if (!labels)
                        continue;
                if (x != std::floor(x) || std::fabs(x) > 2147483647.0) {
                        char buf[200];
                        snprintf(buf, sizeof(buf), ": voxel %zu has the value %g, not an integer label (a scalar scan? give \"threshold\")", i, x);
                        return { -EINVAL, path + buf };
                }
                if (x != 0 && found->size() <= VOLUME_MAX_LABELS)
                        found->insert((int64_t)x);
        }
        if (nan) {
                char buf[200];
                snprintf(buf, sizeof(buf), ": %zu voxels are NaN or infinite (the first is voxel %zu): the volume is broken", nan, first);
                return { -EINVAL, path + buf };
        }
        return { 0, "" };
}

failure scan(vtkImageData *img, bool labels, const std::string &path, std::set<int64_t> *found)
{
        vtkDataArray *s = img->GetPointData()->GetScalars();
        size_t n = (size_t)s->GetNumberOfTuples();
        void *p = s->GetVoidPointer(0);
        switch (s->GetDataType()) {
        case VTK_FLOAT:
                return scan_values((float *)p, n, labels, path, found);
        case VTK_DOUBLE:
                return scan_values((double *)p, n, labels, path, found);
        case VTK_UNSIGNED_CHAR:
                return scan_values((unsigned char *)p, n, labels, path, found);
        case VTK_CHAR:
        case VTK_SIGNED_CHAR:
                return scan_values((signed char *)p, n, labels, path, found);
        case VTK_SHORT:
                return scan_values((short *)p, n, labels, path, found);
        case VTK_UNSIGNED_SHORT:
                return scan_values((unsigned short *)p, n, labels, path, found);
        case VTK_INT:
                return scan_values((int *)p, n, labels, path, found);
        case VTK_UNSIGNED_INT:
                return scan_values((unsigned int *)p, n, labels, path, found);
        case VTK_LONG_LONG:
                return scan_values((long long *)p, n, labels, path, found);
        case VTK_UNSIGNED_LONG_LONG:
                return scan_values((unsigned long long *)p, n, labels, path, found);
        case VTK_LONG:
                return scan_values((long *)p, n, labels, path, found);
        case VTK_UNSIGNED_LONG:
                return scan_values((unsigned long *)p, n, labels, path, found);
        default:
                return { -EINVAL, path + ": voxel type " + s->GetDataTypeAsString() + " not supported" };
        }
}

failure to_mesh(vtkPolyData *pd, const std::string &what, brdfc_mesh *m)
{
        vtkPoints *pts = pd->GetPoints();
        vtkDataArray *nrm = pd->GetPointData()->GetNormals();
        vtkCellArray *polys = pd->GetPolys();
        vtkIdType np = pts ? pts->GetNumberOfPoints() : 0, nt = polys ? polys->GetNumberOfCells() : 0;
        if (np == 0 || nt == 0)
                return { -EINVAL, what + ": the surface is empty" };
        if (!nrm)
                return { -EINVAL, what + ": no normals computed" };
        *m = brdfc_mesh{};
        m->positions = (float *)malloc(3 * sizeof(float) * (size_t)np);
        m->normals = (float *)malloc(3 * sizeof(float) * (size_t)np);
        m->indices = (uint32_t *)malloc(3 * sizeof(uint32_t) * (size_t)nt);
        if (!m->positions || !m->normals || !m->indices) {
                mesh_free(m);
                return { -ENOMEM, what + ": out of memory" };
        }
        /* Patient-space millimetres in double, as VTK computed them: a
         * surface far from zero (a CT origin, a table offset) is sent
         * relative to its own centre (brdfc_mesh.origin), so float32
         * quantizes it by its size, not by its distance from zero. */
        std::vector<double> q(3 * (size_t)np);
        for (vtkIdType i = 0; i < np; i++) {
                double n[3];
                pts->GetPoint(i, &q[3 * (size_t)i]);
                nrm->GetTuple(i, n);
                double len = std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
                for (int k = 0; k < 3; k++)
                        m->normals[3 * i + k] = len > 0 ? (float)(n[k] / len) : (k == 2 ? 1.0f : 0.0f);
        }
        static const double zero[3] = { 0, 0, 0 };
        m->n_vertices = (uint32_t)np;
        mesh_set_positions(m, q.data(), zero);
        vtkIdType t = 0;
        vtkNew<vtkIdList> ids;
        polys->InitTraversal();
        while (polys->GetNextCell(ids)) {
                if (ids->GetNumberOfIds() != 3)
                        continue;
                for (int k = 0; k < 3; k++)
                        m->indices[3 * t + k] = (uint32_t)ids->GetId(k);
                t++;
        }
        m->n_vertices = (uint32_t)np;
        m->n_triangles = (uint32_t)t;
        return { 0, "" };
}

struct job {
        const volume_request *q;
        std::string path;
        std::atomic<double> progress{ 0 };
        std::atomic<bool> abort{ false };
        std::atomic<unsigned> stage{ 0 }, stages{ 1 };
        std::vector<volume_surface> out;
        int dims[3] = { 0, 0, 0 };
        double spacing[3] = { 0, 0, 0 };
        std::string format;
};

// One surface: extract, to patient space, smooth, decimate, normals.
failure surface(job *j, vtkImageData *img, const affine &to_world, int64_t label, volume_surface *ret)
{
        const volume_request *q = j->q;
        watch w{ "", &j->progress, &j->abort };
        vtkSmartPointer<vtkPolyDataAlgorithm> extract;
        std::string what = j->path + (q->threshold_mode ? " (threshold)" : " label " + std::to_string(label));
        if (q->threshold_mode) {
                auto fe = vtkSmartPointer<vtkFlyingEdges3D>::New();
                fe->SetValue(0, q->threshold);
                fe->ComputeNormalsOff();
                fe->ComputeGradientsOff();
                fe->ComputeScalarsOff();
                extract = fe;
        } else {
                auto fe = vtkSmartPointer<vtkDiscreteFlyingEdges3D>::New();
                fe->SetValue(0, (double)label);
                fe->ComputeNormalsOff();
                fe->ComputeGradientsOff();
                fe->ComputeScalarsOff();
                extract = fe;
        }
        observe(extract, &w);
        extract->SetInputData(img);
        extract->Update();
        if (j->abort.load())
                return { -ECANCELED, what + ": cancelled" };
        vtkPolyData *raw = extract->GetOutput();
        vtkIdType n_raw = raw->GetNumberOfPolys();
        uint32_t max_tris = q->max_triangles ? q->max_triangles : VOLUME_MAX_TRIANGLES;
        if (n_raw == 0)
                return { -EINVAL, what + (q->threshold_mode ? ": no voxel crosses the threshold, the surface is empty"
                                                             : ": the surface is empty") };
        if ((uint64_t)n_raw > max_tris) {
                char buf[200];
                snprintf(buf, sizeof(buf), ": %lld triangles extracted, more than the limit of %u (crop or downsample the volume)",
                         (long long)n_raw, max_tris);
                return { -E2BIG, what + buf };
        }
        vtkNew<vtkMatrix4x4> mat;
        for (int r = 0; r < 4; r++)
                for (int c = 0; c < 4; c++)
                        mat->SetElement(r, c, to_world.m[4 * r + c]);
        vtkNew<vtkTransform> xf;
        xf->SetMatrix(mat);
        vtkNew<vtkTransformPolyDataFilter> place;
        place->SetTransform(xf);
        place->SetInputConnection(extract->GetOutputPort());
        vtkSmartPointer<vtkAlgorithm> last = place.Get();
        vtkNew<vtkWindowedSincPolyDataFilter> smooth;
        if (q->smooth_iterations) {
                // Slicer's surface smoothing: windowed sinc, normalized
                // coordinates, no feature-edge or boundary smoothing.
                smooth->SetNumberOfIterations((int)q->smooth_iterations);
                smooth->SetPassBand(0.05);
                smooth->NormalizeCoordinatesOn();
                smooth->BoundarySmoothingOff();
                smooth->FeatureEdgeSmoothingOff();
                smooth->NonManifoldSmoothingOn();
                smooth->SetInputConnection(last->GetOutputPort());
                observe(smooth, &w);
                last = smooth.Get();
        }
        vtkNew<vtkTriangleFilter> tri;
        vtkNew<vtkQuadricDecimation> deci;
        if (q->target_triangles && (uint64_t)n_raw > q->target_triangles) {
                tri->SetInputConnection(last->GetOutputPort());
                deci->SetInputConnection(tri->GetOutputPort());
                deci->SetTargetReduction(1.0 - (double)q->target_triangles / (double)n_raw);
                deci->VolumePreservationOn();
                observe(deci, &w);
                last = deci.Get();
        }
        vtkNew<vtkPolyDataNormals> normals;
        normals->SetInputConnection(last->GetOutputPort());
        normals->SplittingOff();
        normals->ConsistencyOn();
        normals->AutoOrientNormalsOn(); // outward, whatever the voxel axes' handedness
        normals->ComputePointNormalsOn();
        normals->ComputeCellNormalsOff();
        observe(normals, &w);
        normals->Update();
        if (j->abort.load())
                return { -ECANCELED, what + ": cancelled" };
        if (!w.errors.empty())
                return { -EINVAL, what + ": " + w.errors };
        volume_surface s{};
        s.label = q->threshold_mode ? 0 : label;
        s.extracted_triangles = (uint32_t)n_raw;
        failure f = to_mesh(normals->GetOutput(), what, &s.mesh);
        if (f.code < 0)
                return f;
        *ret = s;
        return { 0, "" };
}

failure run(job *j)
{
        const volume_request *q = j->q;
        uint64_t max_voxels = q->max_voxels ? q->max_voxels : VOLUME_MAX_VOXELS;
        watch w{ "", &j->progress, &j->abort };
        volume_in v;
        struct stat st;
        failure f;

        if (stat(j->path.c_str(), &st) < 0)
                return { -errno, j->path + ": " + strerror(errno) };
        if (S_ISDIR(st.st_mode)) {
                if (!q->threshold_mode)
                        return { -EINVAL, j->path + ": a DICOM series is a scalar scan: give \"threshold\" (label maps: NIfTI or NRRD)" };
                f = read_dicom(j->path, &w, max_voxels, &v);
        } else if (ends_with(j->path, ".nii") || ends_with(j->path, ".nii.gz")) {
                f = read_nifti(j->path, &w, max_voxels, &v);
        } else if (ends_with(j->path, ".nrrd") || ends_with(j->path, ".nhdr")) {
                f = read_nrrd(j->path, &w, max_voxels, &v);
        } else {
                return { -EINVAL, j->path + ": unknown volume format (.nii, .nii.gz, .nrrd, .nhdr or a DICOM folder)" };
        }
        if (f.code < 0)
                return f;
        v.image->GetDimensions(j->dims);
        for (int k = 0; k < 3; k++)
                j->spacing[k] = std::sqrt(v.data_to_lps.m[k] * v.data_to_lps.m[k] + v.data_to_lps.m[4 + k] * v.data_to_lps.m[4 + k] +
                                          v.data_to_lps.m[8 + k] * v.data_to_lps.m[8 + k]) *
                                v.image->GetSpacing()[k];
        j->format = v.format;
        std::set<int64_t> found;
        f = scan(v.image, !q->threshold_mode, j->path, &found);
        if (f.code < 0)
                return f;
        affine to_world = v.data_to_lps;
        if (q->ras)
                for (int c = 0; c < 4; c++)
                        to_world.m[c] = -to_world.m[c], to_world.m[4 + c] = -to_world.m[4 + c];
        std::vector<int64_t> labels;
        if (q->threshold_mode) {
                labels.push_back(0);
        } else if (q->n_labels) {
                for (uint32_t i = 0; i < q->n_labels; i++) {
                        if (!found.count(q->labels[i])) {
                                std::string have;
                                int k = 0;
                                for (int64_t l : found) {
                                        if (k++ == 16) {
                                                have += ", ...";
                                                break;
                                        }
                                        have += (have.empty() ? "" : ", ") + std::to_string(l);
                                }
                                return { -EINVAL, j->path + ": label " + std::to_string(q->labels[i]) +
                                                          " is not in the volume (it has " + (have.empty() ? "none" : have) + ")" };
                        }
                        labels.push_back(q->labels[i]);
                }
        } else {
                if (found.empty())
                        return { -EINVAL, j->path + ": no labels in the volume (every voxel is 0)" };
                if (found.size() > VOLUME_MAX_LABELS)
                        return { -E2BIG, j->path + ": more than " + std::to_string(VOLUME_MAX_LABELS) +
                                                 " labels (a scalar scan? give \"threshold\", or select \"labels\")" };
                labels.assign(found.begin(), found.end());
        }
        j->stages = (unsigned)labels.size();
        for (size_t i = 0; i < labels.size(); i++) {
                j->stage = (unsigned)i;
                j->progress = 0;
                volume_surface s;
                f = surface(j, v.image, to_world, labels[i], &s);
                if (f.code < 0)
                        return f;
                j->out.push_back(s);
        }
        return { 0, "" };
}

void free_surfaces(std::vector<volume_surface> &v)
{
        for (auto &s : v)
                mesh_free(&s.mesh);
        v.clear();
}

} // namespace

extern "C" bool volume_supported(void)
{
        return true;
}

extern "C" void volume_set_progress(bool on)
{
        g_progress = on;
}

extern "C" int volume_extract(const struct volume_request *q, struct volume_result *ret, struct core_error *err)
{
        // VTK's messages come back through error events; nothing on stderr.
        vtkOutputWindow::GetInstance()->SetDisplayModeToNever();
        job j;
        j.q = q;
        j.path = q->path;
        auto t0 = std::chrono::steady_clock::now();
        failure f;
        try {
                // The worker: the pipeline runs there while this thread
                // polls for cancellation and draws progress.
                std::future<failure> fut = std::async(std::launch::async, [&j] { return run(&j); });
                bool drawn = g_progress;
                if (drawn) // at once: a small volume may be done before the first tick
                        fprintf(stderr, "\rbrdfctl: %s: reading and extracting\033[K", j.path.c_str());
                while (fut.wait_for(std::chrono::milliseconds(100)) != std::future_status::ready) {
                        if (mesh_import_cancelled())
                                j.abort = true;
                        if (g_progress) {
                                fprintf(stderr, "\rbrdfctl: %s: surface %u/%u %3.0f%%\033[K", j.path.c_str(),
                                        j.stage.load() + 1, j.stages.load(), 100.0 * j.progress.load());
                                drawn = true;
                        }
                }
                if (drawn)
                        fprintf(stderr, "\r\033[K");
                f = fut.get();
        } catch (const std::exception &e) {
                f = { -ENOMEM, j.path + ": " + e.what() };
        }
        if (f.code == 0 && j.abort)
                f = { -ECANCELED, j.path + ": cancelled" };
        if (f.code < 0) {
                free_surfaces(j.out);
                return core_error_set(err, f.code, "%s", f.msg.c_str());
        }
        volume_result r{};
        r.surfaces = (volume_surface *)calloc(j.out.size(), sizeof(volume_surface));
        if (!r.surfaces) {
                free_surfaces(j.out);
                return core_error_set(err, -ENOMEM, "%s: out of memory", j.path.c_str());
        }
        for (size_t i = 0; i < j.out.size(); i++)
                r.surfaces[i] = j.out[i];
        r.n_surfaces = (uint32_t)j.out.size();
        for (int k = 0; k < 3; k++)
                r.dims[k] = j.dims[k], r.spacing[k] = j.spacing[k];
        snprintf(r.format, sizeof(r.format), "%s", j.format.c_str());
        r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        *ret = r;
        return 0;
}

extern "C" void volume_result_free(struct volume_result *r)
{
        for (uint32_t i = 0; r->surfaces && i < r->n_surfaces; i++)
                mesh_free(&r->surfaces[i].mesh);
        free(r->surfaces);
        r->surfaces = nullptr;
        r->n_surfaces = 0;
}

#ifdef BRDFCTL_MODULE
extern "C" __attribute__((visibility("default"))) const struct volume_module brdfctl_volume_module = {
        volume_supported, volume_extract, volume_result_free, volume_set_progress,
};
#endif
