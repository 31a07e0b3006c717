-- Leases: a running job carries the time until which its worker holds it. The worker
-- renews it while the job runs; a job whose lease has expired (its worker died or hung)
-- goes back to the queue at the next claim by any worker, without a restart.

ALTER TABLE jobs ADD COLUMN lease_until TEXT;
