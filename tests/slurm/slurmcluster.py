"""A real single-node Slurm cluster (Debian slurm-wlm 22.05 + munge), all
of it under one temporary directory: a private munged (its own key and
socket), slurmctld and slurmd with a generated slurm.conf on loopback and
high ports, started and stopped by PID. Used by tests/slurm/test_slurm.py
and bench/slurm/bench_slurm.py.

What Debian's Slurm needs on one machine without systemd (issue 17):
SLURM_CONF exported to every client command and job (without it the
clients look the controller up in DNS); PlugStackConfig pointing at an
empty file; AuthInfo=socket=... for the private munged, whose socket
directory must be mode 0755; slurmd started only once slurmctld listens,
with the node named explicitly; NoCtldInAddrAny,NoInAddrAny to stay on
loopback; daemon output to files, never to the caller's stdout."""
import os
import shutil
import signal
import socket
import subprocess
import time

BINARIES = ('munged', 'slurmctld', 'slurmd', 'sbatch', 'squeue', 'scontrol', 'scancel')


def find_binaries():
    """{name: path} of the binaries, or None when one is absent."""
    paths = {}
    for b in BINARIES:
        p = shutil.which(b) or shutil.which(b, path='/usr/sbin:/usr/bin:/sbin:/bin')
        if not p:
            return None
        paths[b] = p
    return paths


def free_port():
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def wait_port(port, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(('127.0.0.1', port), timeout=1):
                return True
        except OSError:
            time.sleep(0.1)
    return False


class Cluster:
    def __init__(self, tmp, cpus=2, node='brdfnode', partition='debug', extra_conf=''):
        self.bin = find_binaries()
        self.tmp = tmp
        self.cpus = cpus
        self.node = node
        self.partition = partition
        self.extra_conf = extra_conf
        self.procs = []
        self.env = dict(os.environ)
        self.conf = os.path.join(tmp, 'slurm', 'slurm.conf')
        self.env['SLURM_CONF'] = self.conf

    def _spawn(self, name, argv):
        log = open(os.path.join(self.tmp, name + '.out'), 'wb')
        p = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                             env=self.env, start_new_session=True)
        log.close()
        self.procs.append((name, p))
        return p

    def start(self, timeout=120):
        t = self.tmp
        mdir, sdir = os.path.join(t, 'munge'), os.path.join(t, 'slurm')
        for d in (mdir, sdir, os.path.join(sdir, 'state'), os.path.join(sdir, 'spool')):
            os.makedirs(d, exist_ok=True)
        os.chmod(mdir, 0o755)   # munged refuses a socket directory others could write
        key = os.path.join(mdir, 'munge.key')
        with open(key, 'wb') as f:
            f.write(os.urandom(1024))
        os.chmod(key, 0o400)
        self.munge_socket = os.path.join(mdir, 'munge.socket')
        self._spawn('munged', [self.bin['munged'], '-F', '--force', '--key-file=' + key,
                               '--socket=' + self.munge_socket, '--pid-file=' + os.path.join(mdir, 'munged.pid'),
                               '--log-file=' + os.path.join(mdir, 'munged.log'),
                               '--seed-file=' + os.path.join(mdir, 'munged.seed')])
        deadline = time.monotonic() + timeout
        while not os.path.exists(self.munge_socket):
            if time.monotonic() > deadline or self.procs[-1][1].poll() is not None:
                raise RuntimeError('munged did not start: ' + self.log('munged'))
            time.sleep(0.05)
        self.ctld_port, self.slurmd_port = free_port(), free_port()
        host = socket.gethostname().split('.')[0]
        empty = os.path.join(sdir, 'plugstack.conf')
        open(empty, 'w').close()
        with open(self.conf, 'w') as f:
            f.write(f"""ClusterName=brdftest
SlurmctldHost={host}(127.0.0.1)
SlurmctldPort={self.ctld_port}
SlurmdPort={self.slurmd_port}
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket={self.munge_socket}
CommunicationParameters=NoCtldInAddrAny,NoInAddrAny
StateSaveLocation={sdir}/state
SlurmdSpoolDir={sdir}/spool
SlurmctldPidFile={sdir}/slurmctld.pid
SlurmdPidFile={sdir}/slurmd.pid
SlurmctldLogFile={sdir}/slurmctld.log
SlurmdLogFile={sdir}/slurmd.log
PlugStackConfig={empty}
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/filetxt
JobCompLoc={sdir}/jobcomp.txt
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
MpiDefault=none
SwitchType=switch/none
ReturnToService=2
KillWait=5
MinJobAge=600
SlurmctldTimeout=60
SlurmdTimeout=120
{self.extra_conf}
NodeName={self.node} NodeAddr=127.0.0.1 NodeHostname={host} CPUs={self.cpus} State=UNKNOWN
PartitionName={self.partition} Nodes={self.node} Default=YES MaxTime=INFINITE State=UP
""")
        self._spawn('slurmctld', [self.bin['slurmctld'], '-D', '-i', '-f', self.conf])
        if not wait_port(self.ctld_port, timeout):
            raise RuntimeError('slurmctld does not listen: ' + self.log('slurmctld'))
        self._spawn('slurmd', [self.bin['slurmd'], '-D', '-f', self.conf, '-N', self.node])
        while True:
            r = subprocess.run([self.bin['scontrol'], 'show', 'node', self.node, '-o'], env=self.env,
                               capture_output=True, text=True, timeout=60)
            if r.returncode == 0 and ('State=IDLE' in r.stdout or 'State=MIXED' in r.stdout):
                return
            if time.monotonic() > deadline:
                raise RuntimeError(f'node not idle: {r.stdout} {r.stderr} ' + self.log('slurmd'))
            time.sleep(0.2)

    def log(self, name):
        out = []
        for p in (os.path.join(self.tmp, name + '.out'), os.path.join(self.tmp, 'slurm', name + '.log'),
                  os.path.join(self.tmp, 'munge', name + '.log')):
            try:
                with open(p, errors='replace') as f:
                    out.append(f'--- {p}\n' + f.read()[-4000:])
            except OSError:
                pass
        return '\n'.join(out)

    def run(self, *argv, **kw):
        """A Slurm client command with SLURM_CONF set."""
        kw.setdefault('timeout', 120)
        return subprocess.run([self.bin.get(argv[0], argv[0])] + list(argv[1:]), env=self.env,
                              capture_output=True, text=True, **kw)

    def stop(self):
        # Jobs first (their brdfd and brdfctl), then the daemons in reverse.
        # slurmstepd outlives slurmd by design: the jobs must end first.
        try:
            self.run('scancel', '--full', '-u', str(os.getuid()), timeout=30)
            deadline = time.monotonic() + 90
            while time.monotonic() < deadline:
                r = self.run('squeue', '-h', '-o', '%i', timeout=30)
                if r.returncode != 0 or not r.stdout.strip():
                    break
                time.sleep(0.5)
        except Exception:
            pass
        for name, p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(60)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(30)
        self.procs = []
