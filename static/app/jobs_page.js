import { watchJobs } from './progress.js';

watchJobs(Array.from(document.querySelectorAll('tr[data-job]')));
