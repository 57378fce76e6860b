"""The study's pages in the researchers' web app (``/app/studies``, ``/app/method-studies/new``
and the experiment page's "Create the study" button): a front end over ``study_app.services``,
built on the web app's page kit (``server.webapp.pages``) and handed to the web app by the
composition root (``server.app``)."""
